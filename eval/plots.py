#!/usr/bin/env python3
"""Plots of a cider report (report.json), written next to it under plots/.

Called by `cider run` and `cider sweep` (and usable alone: plots.py REPORT.json or SWEEP.json). Needs
Debian's python3-matplotlib. Every figure is drawn from files the pipeline wrote:
report.json, each method's eval folder (texel_errors.csv, views/*.npy) and fit folder
(history.csv, texels.csv). Colour scales are shared between methods so maps compare.
"""
import csv
import json
import os
import sys
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save(fig, path, dpi=110):
    """Lays out, writes and closes a figure; returns its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def file_stem(method):
    """A method's files are named after its eval folder (no ':' or '+' in file names)."""
    return os.path.basename(method["eval"].rstrip("/")).removeprefix("eval-").replace("+", "_")


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def resolve(base, p):
    return p if os.path.isabs(p) else os.path.join(base, p)


def psnr_plot(methods, out):
    names = [m["name"] for m in methods]
    tr = [m["psnr_train_db"] or 0 for m in methods]
    ho = [m["psnr_heldout_db"] or 0 for m in methods]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(names), 3.8))
    ax.bar(x - 0.2, tr, 0.4, label="training views")
    ax.bar(x + 0.2, ho, 0.4, label="held-out views")
    ceil = [m.get("psnr_train_truth_at_texels_db") for m in methods if m.get("psnr_train_truth_at_texels_db")]
    if ceil:
        ax.axhline(max(ceil), color="k", ls="--", lw=1, label="truth at points")
    labelled = False
    for i, m in enumerate(methods):  # what a fit of the method's model class can reach
        r = m.get("psnr_train_reachable_db")
        if r:
            ax.plot([i - 0.4, i + 0.4], [r, r], color="0.3", ls=":", lw=1.5,
                    label=None if labelled else "truth at texels (reachable, training views)")
            labelled = True
    lo = min([v for v in tr + ho if v > 0] + [40]) - 5
    ax.set_ylim(max(0, lo), None)
    ax.set_xticks(x, names)
    ax.set_ylabel("PSNR (dB)")
    ax.set_title("Re-render against the capture")
    ax.legend(fontsize=8, loc="lower right")
    save(fig, out)


def anytime_plot(methods, base, out):
    """Median over every fitted texel of its best-so-far RMS residual against evaluations.

    Each texel's curve is its best objective so far, carried forward after its run ends; before
    its first record it counts as not yet reached (+inf), so the median is drawn from the budget
    at which half the texels have a value. A median of non-increasing curves over a fixed set of
    texels cannot rise."""
    fig, ax = plt.subplots(figsize=(6, 4))
    grid = np.logspace(0, 6, 61)
    for m in methods:
        fit_dir = resolve(base, m["fit"])
        texels = {int(r["texel_id"]): int(r["samples"]) for r in read_csv(os.path.join(fit_dir, "texels.csv"))
                  if r["status"] != "too_few_samples"}
        hist = {}
        for r in read_csv(os.path.join(fit_dir, "history.csv")):
            hist.setdefault(int(r["texel_id"]), []).append((int(r["evaluations"]), float(r["best_objective"])))
        curves = []
        for tid, n in texels.items():
            h = sorted(hist.get(tid, []))
            if not h:
                continue
            ev = np.array([e for e, _ in h], dtype=float)
            ob = np.minimum.accumulate(np.array([o for _, o in h]))  # best so far
            idx = np.searchsorted(ev, grid, side="right") - 1
            val = np.where(idx >= 0, np.sqrt(np.maximum(ob[np.maximum(idx, 0)], 0) / (3 * n)), np.inf)
            curves.append(val)
        if not curves:
            continue
        med = np.median(np.array(curves), axis=0)
        ok = np.isfinite(med)
        ax.loglog(grid[ok], med[ok], label=m["name"])
    ax.set_xlabel("objective evaluations per texel")
    ax.set_ylabel("median best-so-far RMS residual (1/sr)")
    ax.set_title("Anytime curves: median over all fitted texels, final value carried forward", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    save(fig, out)


RUNGS = ["truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"]


def budget_plots(methods, outdir):
    """Waterfall per method: each rung's PSNR (training and held-out), the drop between
    consecutive rungs labelled with the stage it measures."""
    files = []
    for m in methods:
        b = m.get("budget")
        if not b:
            continue
        fig, ax = plt.subplots(figsize=(8, 4))
        x = np.arange(len(RUNGS))
        for off, split, label in ((-0.2, "psnr_train_db", "training views"), (0.2, "psnr_heldout_db", "held-out views")):
            vals = [b.get(r, {}).get(split) for r in RUNGS]
            ys = [v if v is not None else np.nan for v in vals]
            ax.bar(x + off, ys, 0.4, label=label)
            for xi, y in zip(x, ys):
                if np.isfinite(y):
                    ax.text(xi + off, y + 0.2, f"{y:.1f}", ha="center", fontsize=7)
        lo = np.nanmin([b.get(r, {}).get("psnr_train_db") or np.nan for r in RUNGS] +
                       [b.get(r, {}).get("psnr_heldout_db") or np.nan for r in RUNGS])
        ax.set_ylim(max(0, lo - 4) if np.isfinite(lo) else 0, None)
        ax.set_xticks(x, [r.replace("_", " ") for r in RUNGS], fontsize=8)
        ax.set_ylabel("PSNR (dB)")
        ax.set_title(f"{m['name']}: error budget (each rung substitutes truth for one stage)", fontsize=9)
        ax.legend(fontsize=8, loc="lower left")
        ax.grid(True, axis="y", alpha=0.3)
        files.append(save(fig, os.path.join(outdir, f"budget_{file_stem(m)}.png")))
    return files


def sample_error_map(methods, base, outdir):
    """Per-texel relative RMS error of the samples against their exact values (one map: the
    samples are the same for every method)."""
    for m in methods:
        ev = resolve(base, m["eval"])
        info = json.load(open(os.path.join(ev, "eval.json")))
        res = info.get("atlas_resolution", 0)
        rows = read_csv(os.path.join(ev, "texel_errors.csv"))
        if res <= 0 or not rows or "sample_relative_rmse" not in rows[0] or not has_atlas(rows):
            continue
        img = np.full((res, res), np.nan)
        cov = np.full((res, res), np.nan)
        for r in rows:
            i = min(res - 1, int(float(r["u"]) * res))
            j = min(res - 1, int(float(r["v"]) * res))
            if r["sample_relative_rmse"]:
                img[j, i] = max(float(r["sample_relative_rmse"]), 1e-6)
            if r.get("lobe_coverage_min"):
                cov[j, i] = float(r["lobe_coverage_min"])
        if not np.isfinite(img).any():
            continue
        fig, ax = plt.subplots(1, 2, figsize=(10, 4.4))
        cmap = plt.get_cmap("viridis").copy()
        cmap.set_bad("0.85")
        vals = img[np.isfinite(img)]
        im = ax[0].imshow(img, origin="lower", cmap=cmap, extent=(0, 1, 0, 1),
                          norm=matplotlib.colors.LogNorm(vmin=max(1e-5, np.percentile(vals, 2)),
                                                         vmax=max(np.percentile(vals, 98), 1e-4)))
        fig.colorbar(im, ax=ax[0], label="sample relative RMS error")
        ax[0].set_title("samples against their exact values (grey: no samples)", fontsize=9)
        im = ax[1].imshow(cov, origin="lower", cmap=cmap, vmin=0, vmax=1, extent=(0, 1, 0, 1))
        fig.colorbar(im, ax=ax[1], label="least-observed lobe: max over samples / peak")
        ax[1].set_title("lobe coverage (< 0.1 unobserved, >= 0.5 observed)", fontsize=9)
        for a in ax:
            a.set_xlabel("u")
            a.set_ylabel("v")
        return [save(fig, os.path.join(outdir, "samples_vs_truth.png"))]
    return []


def speed_error_plot(methods, out):
    fig, ax = plt.subplots(figsize=(6, 4))
    plotted = 0
    for m in methods:
        t = m.get("seconds_per_texel")
        e_obs = m.get("brdf_relative_rmse_observed")
        e_all = m.get("brdf_relative_rmse")
        if not t or not e_obs:  # no truth errors: a material outside the model family
            continue
        p = ax.scatter([t * 1e3], [e_obs], marker="o", s=40)
        if e_all:
            ax.scatter([t * 1e3], [e_all], marker="x", s=40, color=p.get_facecolor())
        ax.annotate(m["name"], (t * 1e3, e_obs), textcoords="offset points", xytext=(5, 4), fontsize=8)
        plotted += 1
    if plotted:
        ax.set_xscale("log")
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no BRDF errors against truth\n(material outside the model family)",
                ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("median time per texel (ms, one thread)")
    ax.set_ylabel("median relative BRDF error")
    ax.set_title("Speed against error (o: observed directions, x: all directions)")
    ax.grid(True, which="both", alpha=0.3)
    save(fig, out)


def has_atlas(rows):
    """Texels laid out on a UV atlas: a mesh without UVs (surface patches, uv = 0) has
    every texel in one cell, and a map of it would mean nothing."""
    cells = {(r["u"], r["v"]) for r in rows}
    if len(rows) > 1 and len(cells) == 1:
        print("plots.py: no atlas maps: the texels have no UV layout (a mesh without UVs)", file=sys.stderr)
        return False
    return True


def atlas_maps(methods, base, outdir):
    loaded = []
    for m in methods:
        ev = resolve(base, m["eval"])
        info = json.load(open(os.path.join(ev, "eval.json")))
        res = info.get("atlas_resolution", 0)
        rows = read_csv(os.path.join(ev, "texel_errors.csv"))
        if res <= 0 or not rows or not has_atlas(rows):
            continue
        img = np.full((res, res), np.nan)
        for r in rows:
            if r["status"] == "too_few_samples" or not r["brdf_relative_observed"]:
                continue
            i = min(res - 1, int(float(r["u"]) * res))
            j = min(res - 1, int(float(r["v"]) * res))
            img[j, i] = max(float(r["brdf_relative_observed"]), 1e-6)
        if np.isfinite(img).any():  # no truth to score (a plastic scene): no map
            loaded.append((m["name"], file_stem(m), img))
    if not loaded:
        return []
    vals = np.concatenate([im[np.isfinite(im)] for _, _, im in loaded])
    vmin, vmax = max(1e-4, np.percentile(vals, 2)), max(np.percentile(vals, 98), 1e-3)
    files = []
    for name, stem, img in loaded:
        fig, ax = plt.subplots(figsize=(5, 4.4))
        cmap = plt.get_cmap("viridis").copy()
        cmap.set_bad("0.85")
        im = ax.imshow(img, origin="lower", cmap=cmap, norm=matplotlib.colors.LogNorm(vmin=vmin, vmax=vmax),
                       extent=(0, 1, 0, 1))
        fig.colorbar(im, ax=ax, label="relative BRDF error (observed directions)")
        ax.set_xlabel("u")
        ax.set_ylabel("v")
        ax.set_title(f"{name}: error on the texel atlas (grey: not fitted)", fontsize=9)
        files.append(save(fig, os.path.join(outdir, f"atlas_{stem}.png")))
    return files


MODEL_NAMES = ["0 lobes", "0 lobes + normal", "1 lobe", "1 lobe + normal", "2 lobes", "2 lobes + normal"]


def model_maps(methods, base, outdir):
    """The model each texel chose (fits with model selection, +auto) on the atlas."""
    files = []
    for m in methods:
        fit_dir = resolve(base, m["fit"])
        info = json.load(open(os.path.join(fit_dir, "fit.json")))
        if not info.get("settings", {}).get("selection", {}).get("enabled", False):
            continue
        ev = resolve(base, m["eval"])
        res = json.load(open(os.path.join(ev, "eval.json"))).get("atlas_resolution", 0)
        uv = {int(r["texel_id"]): (float(r["u"]), float(r["v"])) for r in read_csv(os.path.join(ev, "texel_errors.csv"))}
        rows = read_csv(os.path.join(fit_dir, "texels.csv"))
        if res <= 0 or not rows or not has_atlas([{"u": u, "v": v} for u, v in uv.values()]):
            continue
        img = np.full((res, res), np.nan)
        counts = [0] * len(MODEL_NAMES)
        for r in rows:
            tid = int(r["texel_id"])
            if r["status"] == "too_few_samples" or tid not in uv:
                continue
            k = 2 * int(r["lobes"]) + int(r["normal_fitted"])
            counts[k] += 1
            u, v = uv[tid]
            img[min(res - 1, int(v * res)), min(res - 1, int(u * res))] = k
        fig, ax = plt.subplots(figsize=(5.6, 4.4))
        cmap = matplotlib.colors.ListedColormap(plt.get_cmap("tab10").colors[: len(MODEL_NAMES)])
        cmap.set_bad("0.85")
        im = ax.imshow(img, origin="lower", cmap=cmap, vmin=-0.5, vmax=len(MODEL_NAMES) - 0.5, extent=(0, 1, 0, 1))
        bar = fig.colorbar(im, ax=ax, ticks=range(len(MODEL_NAMES)))
        bar.ax.set_yticklabels([f"{n} ({c})" for n, c in zip(MODEL_NAMES, counts)], fontsize=8)
        ax.set_xlabel("u")
        ax.set_ylabel("v")
        ax.set_title(f"{m['name']}: model chosen per texel (grey: not fitted)", fontsize=9)
        files.append(save(fig, os.path.join(outdir, f"model_{file_stem(m)}.png")))
    return files


def srgb(x):
    """Display values (gamma 2.2); the scores use linear values."""
    return np.clip(x, 0, 1) ** (1 / 2.2)


def load_comparisons(methods, base):
    """(method, comparison, capture, re-render, |difference| with NaN off the scored mask) for
    each method's comparison images (eval's views/*.npy); report_html.py reads them too."""
    loaded = []
    for m in methods:
        ev = resolve(base, m["eval"])
        info = json.load(open(os.path.join(ev, "eval.json")))
        for c in info.get("comparisons", []):
            stem = os.path.join(ev, "views", c["split"])
            try:
                cap = np.load(stem + "_captured.npy")
                ren = np.load(stem + "_rendered.npy")
                mask = np.load(stem + "_mask.npy")
            except OSError:
                continue
            diff = np.where(mask > 0, np.abs(cap - ren).mean(axis=2), np.nan)
            loaded.append((m, c, cap, ren, diff))
    return loaded


def difference_scale(diffs):
    """The top of one colour scale for these difference maps: their 99.5th percentile, >= 0.05."""
    return max([0.05] + [float(np.nanpercentile(d, 99.5)) for d in diffs if np.isfinite(d).any()])


def view_figures(methods, base, outdir):
    """Capture, re-render and difference for each method's comparison images; the
    difference uses one colour scale across methods and splits so the figures compare."""
    loaded = load_comparisons(methods, base)
    if not loaded:
        return []
    vmax = difference_scale([d for *_, d in loaded])
    files = []
    for m, c, cap, ren, diff in loaded:
        fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
        ax[0].imshow(srgb(cap))
        ax[0].set_title(f"capture ({c['image']})", fontsize=8)
        ax[1].imshow(srgb(ren))
        psnr = c.get("psnr_db")
        ax[1].set_title(f"{m['name']} re-render" + (f", {psnr:.2f} dB" if psnr else ""), fontsize=8)
        cmap = plt.get_cmap("magma").copy()
        cmap.set_bad("0.3")
        im = ax[2].imshow(diff, cmap=cmap, vmin=0, vmax=vmax)
        ax[2].set_title("|capture - re-render| (tone-mapped, mean of RGB; grey: not scored)", fontsize=8)
        fig.colorbar(im, ax=ax[2])
        for a in ax:
            a.set_axis_off()
        fig.suptitle(f"{m['name']}, {c['split']} view {c['view']}", fontsize=9)
        files.append(save(fig, os.path.join(outdir, f"view_{file_stem(m)}_{c['split']}.png"), dpi=100))
    return files


RUNGS = ["truth_at_points", "truth_at_texels", "perfect_samples", "true_cameras", "as_measured"]


def rig_variant_plots(sweep, rows, methods, outdir):
    """A rig axis: per variant and method, the budget rungs' held-out PSNR, and the capture cost."""
    variants = list(dict.fromkeys(r.get("rig", "") for r in rows))
    if len(variants) < 2:
        return []
    made = []
    for m in methods:
        fig, ax = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 1.3]})
        width = 0.8 / len(RUNGS)
        for k, rung in enumerate(RUNGS):
            ys = []
            for v in variants:
                q = [r for r in rows if r["method"] == m and r.get("rig") == v]
                val = q[0].get(f"budget_{rung}_heldout_db") if q else None
                ys.append(np.nan if val is None else val)
            ax[0].bar(np.arange(len(variants)) + (k - (len(RUNGS) - 1) / 2) * width, ys, width, label=rung)
        ax[0].set_xticks(range(len(variants)), variants, fontsize=8)
        shown = [r.get(f"budget_{k}_heldout_db") for r in rows for k in RUNGS if r["method"] == m]
        shown = [v for v in shown if v is not None]
        if shown:
            ax[0].set_ylim(max(0.0, min(shown) - 3), max(shown) + 2)
        ax[0].set_ylabel("PSNR held-out (dB)")
        ax[0].legend(fontsize=7, ncol=3)
        ax[0].grid(True, axis="y", alpha=0.3)
        caps = [next((r.get("captures") or 0 for r in rows if r.get("rig") == v), 0) for v in variants]
        secs = [next((r.get("render_s") or 0 for r in rows if r.get("rig") == v), 0) for v in variants]
        ax[1].bar(range(len(variants)), caps, color="0.6")
        ax[1].set_xticks(range(len(variants)), variants, fontsize=8, rotation=30)
        ax[1].set_ylabel("captures (images)")
        for i, t in enumerate(secs):
            ax[1].annotate(f"{t:.0f} s", (i, caps[i]), ha="center", va="bottom", fontsize=8)
        ax[1].set_title("capture cost (render time above)", fontsize=9)
        fig.suptitle(f"{sweep['config'].get('name', 'sweep')}: {m}, error budget per rig variant", fontsize=10)
        made.append(save(fig, os.path.join(outdir, f"sweep_rig_{m.replace(':', '-').replace('+', '_')}.png")))
    return made


def sweep_plots(sweep, outdir):
    """Error against each study axis that varies, and error against time, one line per method."""
    rows = sweep["rows"]
    made = []
    methods = sorted({r["method"] for r in rows})
    for axis, label in (("relative_noise_at_white", "relative sensor noise at white"),
                        ("normal_noise_deg", "normal noise (deg)"),
                        ("camera_error_deg", "camera pose error (deg)"),
                        ("camera_error_mm", "camera centre error (mm)"),
                        ("atlas", "texels per UV unit"),
                        ("max_generations", "DE generation budget")):
        if len({r.get(axis, 0) for r in rows}) < 2:  # older sweep.json files lack some axes
            continue
        fig, ax = plt.subplots(1, 3, figsize=(15, 4))
        for m in methods:
            pts = {}
            for r in rows:
                # atlas 0 is --atlas auto: its resolution is the scene's, not a point on this axis
                if r["method"] == m and not (axis == "atlas" and r.get(axis) == 0):
                    pts.setdefault(r.get(axis, 0), []).append(r)
            xs = sorted(pts)
            err = [np.median([q["brdf_relative_rmse_observed"] or np.nan for q in pts[x]]) for x in xs]
            ps = [np.median([q["psnr_heldout_db"] or np.nan for q in pts[x]]) for x in xs]
            wall = [np.median([q.get("fit_wall_s") or np.nan for q in pts[x]]) for x in xs]
            ax[0].plot(xs, err, "o-", label=m)
            ax[1].plot(xs, ps, "o-", label=m)
            ax[2].plot(xs, wall, "o-", label=m)
        ax[0].set_yscale("log")
        ax[0].set_xlabel(label)
        ax[0].set_ylabel("median relative BRDF error (observed dirs)")
        ax[1].set_xlabel(label)
        ax[1].set_ylabel("PSNR held-out (dB)")
        ax[2].set_yscale("log")
        ax[2].set_xlabel(label)
        ax[2].set_ylabel("fit wall time (s, refinement included)")
        for a in ax:
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8)
        fig.suptitle(f"{sweep['config'].get('name', 'sweep')}: error against {label}", fontsize=10)
        made.append(save(fig, os.path.join(outdir, f"sweep_{axis}.png")))
    made += rig_variant_plots(sweep, rows, methods, outdir)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    panels = (
        (lambda r: r["seconds_per_texel"], lambda r: r["seconds_per_texel"] * 1e3, "brdf_relative_rmse_observed",
         "median per-texel fit time (ms, one thread)", "median relative BRDF error (observed dirs)", True,
         "Error against time, every grid point"),
        (lambda r: r.get("fit_wall_s") and r.get("texels_fitted"), lambda r: 1e3 * r["fit_wall_s"] / r["texels_fitted"],
         "psnr_heldout_db", "fit wall time per fitted texel (ms, refinement included)", "PSNR held-out (dB)", False,
         "PSNR against wall time, every grid point"))
    for ax, (has, x, y, xlabel, ylabel, log_y, title) in zip(axes, panels):
        for m in methods:
            pts = [r for r in rows if r["method"] == m and has(r)]
            ax.scatter([x(r) for r in pts], [r[y] for r in pts], label=m)
        ax.set_xscale("log")
        if log_y:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(title)
    made.append(save(fig, os.path.join(outdir, "sweep_time.png")))
    return made


def main():
    report_path = sys.argv[1]
    base = os.path.dirname(os.path.abspath(report_path))
    report = json.load(open(report_path))
    if report.get("format") == "cider-sweep":
        outdir = os.path.join(base, "plots")
        os.makedirs(outdir, exist_ok=True)
        print("\n".join(os.path.relpath(f, base) for f in sweep_plots(report, outdir)))
        return
    methods = report["methods"]
    outdir = os.path.join(base, "plots")
    os.makedirs(outdir, exist_ok=True)
    made = []
    psnr_plot(methods, os.path.join(outdir, "psnr.png"))
    made.append("plots/psnr.png")
    anytime_plot(methods, base, os.path.join(outdir, "anytime.png"))
    made.append("plots/anytime.png")
    speed_error_plot(methods, os.path.join(outdir, "speed_error.png"))
    made.append("plots/speed_error.png")
    made += [os.path.relpath(f, base) for f in budget_plots(methods, outdir)]
    made += [os.path.relpath(f, base) for f in sample_error_map(methods, base, outdir)]
    made += [os.path.relpath(f, base) for f in atlas_maps(methods, base, outdir)]
    made += [os.path.relpath(f, base) for f in model_maps(methods, base, outdir)]
    made += [os.path.relpath(f, base) for f in view_figures(methods, base, outdir)]
    print("\n".join(made))


if __name__ == "__main__":
    main()
