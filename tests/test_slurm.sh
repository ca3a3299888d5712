#!/usr/bin/env bash
# Slurm.ShardedRunAndSweepEqualOneProcess: on a single-node Slurm cluster started on this machine
# (scripts/slurm-local), `cider run --slurm 3` and `cider sweep --slurm 2` submit their job arrays
# and merge jobs through the real sbatch; their folders must hold what the same run and sweep
# give in one process (tests/compare_runs.py). A cluster that cannot start fails the test with
# the daemons' logs. Usage: test_slurm.sh CIDER_BINARY (from the repository root).
set -euo pipefail
cider=$(realpath "$1")
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
work=$(mktemp -d /tmp/cider_test_slurm_XXXXXX)
passed=0
finish() {
  "$root/scripts/slurm-local" stop "$work/cluster" || true
  if [ "$passed" = 1 ]; then rm -rf "$work"; else echo "test_slurm: kept $work for inspection" >&2; fi
}
trap finish EXIT

"$root/scripts/slurm-local" start "$work/cluster"
export SLURM_CONF=$work/cluster/slurm.conf

# A small rig: 4 x 2 views of 64 x 48 pixels, 4 lamps, true cameras (no calibration session).
python3 tests/tiny_rig.py scenes/rig_default.json "$work/rig.json"

run_args=(run scenes/figurine.gltf --rig "$work/rig.json" --methods lm,cider:fast --max-generations 15 --cameras true
          --atlas 16 --min-samples 8 --no-plots --quiet)
"$cider" "${run_args[@]}" --out "$work/one_process" > /dev/null
"$cider" "${run_args[@]}" --out "$work/slurm_shard" --slurm 3 --slurm-cpus 1 --slurm-mem 900 --slurm-wait
for job in render resample fit fit-merge eval report; do
  [ -f "$work/slurm_shard/slurm/$job.sbatch" ] || { echo "test_slurm: no $job.sbatch" >&2; exit 1; }
done
[ "$(ls "$work"/slurm_shard/slurm/logs/render_*.log | wc -l)" = 3 ] || { echo "test_slurm: not 3 render task logs" >&2; exit 1; }
python3 tests/compare_runs.py run "$work/one_process" "$work/slurm_shard"
# Not an empty comparison: both methods fitted texels over several tiles, scored on every view.
python3 - "$work/slurm_shard" <<'EOF'
import glob, json, sys
evals = sorted(glob.glob(sys.argv[1] + "/eval-*/eval.json"))
assert len(evals) == 2, evals
for e in evals:
    ev = json.load(open(e))
    assert ev["truth"]["texels_scored"] >= 64, (e, ev["truth"]["texels_scored"])
    assert len(ev["per_view"]) == 8 and ev["psnr"]["train"]["images"] > 0, e
    assert len(ev["timings_s"]["shards"]) == 3, e
tiles = glob.glob(sys.argv[1] + "/fit-lm/tiles/tile_*.csv")
assert len(tiles) >= 3, tiles
print("test_slurm: %d evaluations of fits over %d tiles" % (len(evals), len(tiles)))
EOF

cat > "$work/sweep.json" <<EOF
{ "name": "slurm test", "scene": "$root/scenes/figurine.gltf", "rig": "$work/rig.json",
  "base": { "atlas": 16, "cameras": "true", "max_generations": 15, "min_samples": 8 },
  "grid": { "noise_gain": [0, 400], "methods": ["lm", "cider:fast"] } }
EOF
"$cider" sweep "$work/sweep.json" --out "$work/sweep_one" --no-plots --quiet > /dev/null
"$cider" sweep "$work/sweep.json" --out "$work/sweep_all" --no-plots --quiet --slurm 2 --slurm-cpus 1 --slurm-mem 900 --slurm-wait
python3 tests/compare_runs.py sweep "$work/sweep_one" "$work/sweep_all"
passed=1
