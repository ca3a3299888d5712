#!/usr/bin/env bash
# Install.ToolLibrariesAndDataWorkFromAnyDirectory: `cmake --install` into a fresh prefix, then,
# from an empty directory and with the source tree out of reach (CIDER_DATA_DIR unset, the
# installed binary outside the build tree): the tool finds its installed data (`--data-dir`,
# the default rig, the plotting script), `cider run` on an installed scene completes, a CMake
# project outside the tree finds the package and links cider::fitter, and `import cider`
# works from the prefix.
# Usage: test_install.sh BUILD_DIR PYTHON (the configured and built tree, the interpreter the
# module was built for).
set -euo pipefail
build=$(realpath "$1")
python=${2:-python3}
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d /tmp/cider_test_install_XXXXXX)
passed=0
finish() { if [ "$passed" = 1 ]; then rm -rf "$work"; else echo "test_install: kept $work for inspection" >&2; fi; }
trap finish EXIT
fail() { echo "test_install: $*" >&2; exit 1; }
unset CIDER_DATA_DIR

prefix=$work/prefix
cmake --install "$build" --prefix "$prefix" > "$work/install.log"
for f in bin/cider lib/libcider_fitter.a lib/python3/dist-packages/cider/__init__.py include/cider/fit/surface.h lib/cmake/cider/ciderConfig.cmake \
         share/cider/scenes/figurine.gltf share/cider/scenes/rig_default.json share/cider/scenes/sweeps/noise.json \
         share/cider/eval/plots.py; do
  [ -f "$prefix/$f" ] || fail "cmake --install put no $f under the prefix"
done

mkdir "$work/empty"
cd "$work/empty"
cider=$prefix/bin/cider
[ "$("$cider" --data-dir)" = "$prefix/share/cider" ] || fail "cider --data-dir printed $("$cider" --data-dir), not $prefix/share/cider"
# $CIDER_DATA_DIR overrides the lookup; a folder without the data is an error naming it.
[ "$(CIDER_DATA_DIR="$prefix/share/cider/" "$cider" --data-dir)" = "$prefix/share/cider" ] || fail "CIDER_DATA_DIR was not used"
if CIDER_DATA_DIR="$work/empty" "$cider" --data-dir > env.log 2>&1; then fail "CIDER_DATA_DIR without data was accepted"; fi
grep -q "CIDER_DATA_DIR=$work/empty: not a cider data folder" env.log || fail "unclear error for a bad CIDER_DATA_DIR: $(cat env.log)"
rm env.log
# The default rig (no --rig) comes from the installed data: one view of the full rig.
"$cider" render "$prefix/share/cider/scenes/figurine.gltf" --views 0 --out capture --quiet > render.log
grep -q "1 views rendered" render.log || fail "render with the installed default rig: $(cat render.log)"

# A small rig made from the installed one: 4 x 2 views of 64 x 48 pixels, 4 lamps, true cameras.
python3 "$root/tests/tiny_rig.py" "$prefix/share/cider/scenes/rig_default.json" rig.json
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

# The Python module installed with the rest: imported from the prefix (not the build tree), it
# finds the installed data and runs a stage.
export PYTHONPATH=$prefix/lib/python3/dist-packages PYTHONDONTWRITEBYTECODE=1
"$python" -c "import cider" || fail "python3 -c 'import cider' failed with the module installed under the prefix"
"$python" - "$prefix" <<'PY' || fail "the installed Python module does not work from the prefix"
import os, sys, cider
prefix = sys.argv[1]
assert cider.__file__.startswith(prefix), cider.__file__
assert cider.data_dir() == prefix + "/share/cider", cider.data_dir()
cider.cli("samples", "synth", "--out", "synth.bin", "--grid", "2")
assert len(cider.load_samples("synth.bin")) == 4
PY

passed=1
echo "test_install: installed tool, data, package, Python module and downstream link all work from $prefix"
