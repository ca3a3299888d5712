#!/usr/bin/env bash
# Install.ToolLibrariesAndDataWorkFromAnyDirectory: `cmake --install` into a fresh prefix, then,
# from an empty directory and with the source tree out of reach (CIDER_DATA_DIR unset, the
# installed binary outside the build tree): the tool finds its installed data (`--data-dir`,
# the default rig, the plotting script), `cider run` on an installed scene completes, and a
# CMake project outside the tree finds the package and links cider::fitter.
# Usage: test_install.sh BUILD_DIR (the configured and built tree).
set -euo pipefail
build=$(realpath "$1")
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d /tmp/cider_test_install_XXXXXX)
passed=0
finish() { if [ "$passed" = 1 ]; then rm -rf "$work"; else echo "test_install: kept $work for inspection" >&2; fi; }
trap finish EXIT
fail() { echo "test_install: $*" >&2; exit 1; }
unset CIDER_DATA_DIR

prefix=$work/prefix
cmake --install "$build" --prefix "$prefix" > "$work/install.log"
for f in bin/cider lib/libcider_fitter.a include/cider/fit/surface.h lib/cmake/cider/ciderConfig.cmake \
         share/cider/scenes/figurine.gltf share/cider/scenes/rig_default.json share/cider/scenes/sweeps/noise.json \
         share/cider/eval/plots.py; do
  [ -f "$prefix/$f" ] || fail "cmake --install put no $f under the prefix"
done

mkdir "$work/empty"
cd "$work/empty"
cider=$prefix/bin/cider
[ "$("$cider" --data-dir)" = "$prefix/share/cider" ] || fail "cider --data-dir printed $("$cider" --data-dir), not $prefix/share/cider"
# The default rig (no --rig) comes from the installed data: one view of the full rig.
"$cider" render "$prefix/share/cider/scenes/figurine.gltf" --views 0 --out capture --quiet > render.log
grep -q "1 views rendered" render.log || fail "render with the installed default rig: $(cat render.log)"

# A small rig made from the installed one: 4 x 2 views of 64 x 48 pixels, 4 lamps, true cameras.
python3 - "$prefix/share/cider/scenes/rig_default.json" rig.json <<'PY'
import json, sys
rig = json.load(open(sys.argv[1]))
rig.pop("calibration_target", None)
rig["turntable"]["angles_deg"] = [0, 90, 180, 270]
rig["cameras"]["elevations_deg"] = [20, 50]
rig["cameras"]["intrinsics"] = {"width": 64, "height": 48, "fx": 170, "fy": 170, "cx": 31.5, "cy": 23.5}
rig["lamps"]["arm_angles_deg"] = [45]
rig["lamps"]["elevations_deg"] = [10, 30, 50, 70]
rig["lamps"]["intensity_W_per_sr"] = [0.36] * 4
rig["held_out"] = [{"turntable": 1, "camera": 1}]
rig["render"]["spp"] = 1
json.dump(rig, open(sys.argv[2], "w"), indent=2)
PY
"$cider" run "$prefix/share/cider/scenes/figurine.gltf" --rig rig.json --out run --methods lm --cameras true \
    --atlas 16 --min-samples 8 --quiet > run.log 2>&1 || fail "cider run from the install failed: $(tail -5 run.log)"
[ -f run/report.md ] && [ -f run/eval-lm/eval.json ] || fail "cider run wrote no report.md / eval-lm/eval.json"
python3 - run/eval-lm/eval.json <<'PY' || fail "the run scored too little to count"
import json, sys
ev = json.load(open(sys.argv[1]))
assert ev["truth"]["texels_scored"] >= 64 and ev["psnr"]["train"]["images"] > 0, ev["truth"]
PY
[ -f run/plots/psnr.png ] || fail "the report's plots were not drawn (installed plots.py not found?): $(grep report run.log)"
# Nothing was written outside the working directory's run folders.
[ "$(ls)" = "$(printf 'capture\nrender.log\nrig.json\nrun\nrun.log')" ] || fail "unexpected files in the working directory: $(ls)"

# A downstream CMake project: find_package(cider) against the prefix, link cider::fitter, run.
cmake -S "$root/tests/downstream" -B "$work/downstream" -G Ninja -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_PREFIX_PATH="$prefix" > "$work/downstream.log" 2>&1 || fail "downstream configure failed: $(tail -20 "$work/downstream.log")"
cmake --build "$work/downstream" >> "$work/downstream.log" 2>&1 || fail "downstream build failed: $(tail -20 "$work/downstream.log")"
"$work/downstream/downstream" || fail "the downstream program did not recover its texel"
grep -q "$prefix/lib/cmake/cider" "$work/downstream/CMakeCache.txt" || fail "downstream found a cider other than the prefix's"

passed=1
echo "test_install: installed tool, data, package and downstream link all work from $prefix"
