#!/usr/bin/env python3
"""Checks that two `cider run` folders (or two `cider sweep` folders) hold the same results,
byte for byte where the files have no timing fields, e.g. a run in one process against the same
run sharded under Slurm. The two paths must be of one length: a samples file records its
capture's path. Exits 1 naming every difference.

    compare_runs.py run A B      capture, samples, fits and evaluations of two run folders
    compare_runs.py sweep A B    sweep.csv (without its time columns) and every point's run
"""
import csv
import io
import json
import os
import sys

problems = []

# Fields that are times (or hold times): they differ between any two runs.
CAPTURE_TIMES = ("timings_s",)
EVAL_KEYS = ("psnr", "psnr_reachable", "pixels", "per_view", "comparisons", "truth", "budget", "in_model_family")
SWEEP_TIME_COLUMNS = ("fit_wall_s", "seconds_per_texel", "render_s")


def read(path):
    with open(path, "rb") as f:
        return f.read()


def files_under(root, skip=("shards",)):
    out = set()
    for d, dirs, names in os.walk(root):
        dirs[:] = [x for x in dirs if not (os.path.relpath(os.path.join(d, x), root) in skip or x == "shards")]
        for n in names:
            out.add(os.path.relpath(os.path.join(d, n), root))
    return out


def same(label, a, b):
    if a != b:
        problems.append(label)


def without_seconds(text):
    """texels.csv rows end 'seconds,termination,"message"': drop the seconds."""
    lines = []
    for line in text.decode().splitlines():
        q = line.rfind(',"')
        if q <= 0:
            lines.append(line)
            continue
        termination = line.rfind(",", 0, q)
        seconds = line.rfind(",", 0, termination)
        lines.append(line[:seconds] + line[termination:])
    return lines


def compare_capture(a, b):
    fa, fb = files_under(a), files_under(b)
    same(f"{a}: file lists differ: {sorted(fa ^ fb)[:10]}", fa, fb)
    for name in sorted(fa & fb):
        if name == "manifest.json":
            ma, mb = json.loads(read(os.path.join(a, name))), json.loads(read(os.path.join(b, name)))
            for m in (ma, mb):
                for k in CAPTURE_TIMES:
                    m.pop(k, None)
                if "calibration" in m:
                    m["calibration"].pop("render_s", None)
            same(f"{a}/{name} differs (times aside)", ma, mb)
        else:
            same(f"{a}/{name} differs", read(os.path.join(a, name)), read(os.path.join(b, name)))


def compare_samples(pa, pb, root_a, root_b):
    a, b = read(pa), read(pb)
    a = a.replace(root_a.encode(), root_b.encode())
    # The last 8 bytes are a checksum over the file, which holds the path.
    same(f"{pa} differs (its capture's path aside)", a[:-8], b[:-8])


def compare_fit(a, b):
    same(f"{a}/texels.csv differs (seconds aside)", without_seconds(read(os.path.join(a, "texels.csv"))),
         without_seconds(read(os.path.join(b, "texels.csv"))))


def compare_eval(a, b):
    for name in ["texel_errors.csv"] + sorted(os.path.join("views", n) for n in os.listdir(os.path.join(a, "views"))):
        same(f"{a}/{name} differs", read(os.path.join(a, name)), read(os.path.join(b, name)))
    ea, eb = json.loads(read(os.path.join(a, "eval.json"))), json.loads(read(os.path.join(b, "eval.json")))
    for k in EVAL_KEYS:
        same(f"{a}/eval.json: {k} differs", ea.get(k), eb.get(k))


def compare_run(a, b, name_a, name_b, capture=True):
    if capture:
        compare_capture(os.path.join(a, "capture"), os.path.join(b, "capture"))
    for n in sorted(os.listdir(a)):
        pa, pb = os.path.join(a, n), os.path.join(b, n)
        if n.startswith("samples") and n.endswith(".bin"):
            compare_samples(pa, pb, name_a, name_b)
        elif n.startswith("fit-"):
            compare_fit(pa, pb)
        elif n.startswith("eval-"):
            compare_eval(pa, pb)
        elif n == "budget":
            for m in sorted(os.listdir(pa)):
                compare_fit(os.path.join(pa, m), os.path.join(pb, m))


def sweep_rows(path):
    rows = list(csv.DictReader(io.StringIO(read(path).decode())))
    for r in rows:
        for c in SWEEP_TIME_COLUMNS:
            r.pop(c, None)
    return rows


def compare_sweep(a, b, name_a, name_b):
    same(f"{a}/sweep.csv differs (time columns aside)", sweep_rows(os.path.join(a, "sweep.csv")),
         sweep_rows(os.path.join(b, "sweep.csv")))
    for r in sorted(os.listdir(os.path.join(a, "renders"))):
        compare_capture(os.path.join(a, "renders", r, "capture"), os.path.join(b, "renders", r, "capture"))
    for s in sorted(os.listdir(os.path.join(a, "samples"))):
        compare_samples(os.path.join(a, "samples", s, "samples.bin"), os.path.join(b, "samples", s, "samples.bin"),
                        name_a, name_b)
    for p in sorted(os.listdir(os.path.join(a, "points"))):
        compare_run(os.path.join(a, "points", p), os.path.join(b, "points", p), name_a, name_b, capture=False)


def main():
    if len(sys.argv) != 4 or sys.argv[1] not in ("run", "sweep"):
        print(__doc__, file=sys.stderr)
        return 2
    kind, a, b = sys.argv[1], os.path.abspath(sys.argv[2]), os.path.abspath(sys.argv[3])
    if len(a) != len(b):
        print(f"compare_runs: the paths {a} and {b} must have one length", file=sys.stderr)
        return 2
    (compare_run if kind == "run" else compare_sweep)(a, b, a, b)
    for p in problems:
        print(f"compare_runs: {p}", file=sys.stderr)
    if not problems:
        print(f"compare_runs: {a} and {b} hold the same results")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
