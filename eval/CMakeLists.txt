# The evaluation stage and everything users run end to end: re-rendering with fitted maps,
# scores against the capture and the truth, reports, the whole pipeline and sweeps.
add_library(cider_eval src/metrics.cpp src/texel_map.cpp src/budget.cpp src/evaluate.cpp src/report.cpp src/pipeline.cpp src/sweep.cpp src/slurm.cpp src/refine.cpp)
cider_public_headers(cider_eval)
target_link_libraries(cider_eval PUBLIC cider_renderer cider_fitter cider_measure)
