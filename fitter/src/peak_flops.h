#pragma once
// The core's FMA throughput at the kernels' instruction-set level (cider/isa.h), GFLOP/s, over
// about `seconds`: the roofline's peak in `cider bench fit --parts throughput`.
namespace cider::fit {

double measure_peak_gflops(double seconds);
double measure_peak_gflops_f32(double seconds);

}  // namespace cider::fit
