#!/usr/bin/env python3
"""Writes report.html beside a run's report.md: one self-contained file (no network; images are
data URIs) with report.md's tables and plots and, per compared view (training and held-out),
the capture, each method's re-render and its error map, to compare with a slider or a flip and
to zoom into (docs/evaluation.md, "HTML report").

Usage: report_html.py RUN/report.json   (cider's report stage runs it after plots.py)
Opened as report.html#selftest, the page checks itself (every image decoded, each control
changes what is shown) and writes the verdict into #selftest and the title; the browser test
(tests/test_report_html.sh) reads it.
"""
import base64
import html
import io
import json
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plots  # noqa: E402  (beside this script, installed with it; sets the Agg backend)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def png_uri(rgb):
    """A float image in [0, 1] (H, W, 3) as a PNG data URI."""
    buf = io.BytesIO()
    plt.imsave(buf, np.clip(rgb, 0, 1), format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def file_uri(path):
    with open(path, "rb") as f:
        return "data:image/png;base64," + base64.b64encode(f.read()).decode()


def inline(text):
    """Markdown inline markup of report.md: `code`, *emphasis*, escaped text."""
    parts = re.split(r"(`[^`]*`)", text)
    out = []
    for p in parts:
        if p.startswith("`") and p.endswith("`") and len(p) > 1:
            out.append("<code>" + html.escape(p[1:-1]) + "</code>")
        else:
            out.append(re.sub(r"\*([^*]+)\*", r"<em>\1</em>", html.escape(p)))
    return "".join(out)


def markdown_to_html(md, base):
    """The subset report.md uses: headings, tables, lists, paragraphs, images (embedded)."""
    out, lines, i = [], md.split("\n"), 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{inline(line[level:].strip())}</h{level}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            head, body = rows[0], [r for r in rows[1:] if not all(re.fullmatch(r":?-+:?", c) for c in r)]
            out.append("<table><thead><tr>" + "".join(f"<th>{inline(c)}</th>" for c in head) + "</tr></thead><tbody>")
            num = re.compile(r"[-+]?[\d.]+(e[-+]?\d+)?( / [-+]?[\d.]+)*|–|n/a")
            out += ["<tr>" + "".join(f'<td class="{"num" if num.fullmatch(c) else ""}">{inline(c)}</td>' for c in r)
                    + "</tr>" for r in body]
            out.append("</tbody></table>")
        elif line.startswith("- "):
            out.append("<ul>")
            while i < len(lines) and lines[i].startswith("- "):
                out.append(f"<li>{inline(lines[i][2:])}</li>")
                i += 1
            out.append("</ul>")
        elif re.match(r"!\[[^\]]*\]\([^)]+\)", line):
            alt, src = re.match(r"!\[([^\]]*)\]\(([^)]+)\)", line).groups()
            path = os.path.join(base, src)
            if os.path.exists(path):
                out.append(f'<figure><img class="plot" alt="{html.escape(alt)}" src="{file_uri(path)}">'
                           f"<figcaption>{html.escape(alt)}</figcaption></figure>")
            i += 1
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|", "- ", "![")):
                para.append(lines[i])
                i += 1
            out.append("<p>" + inline(" ".join(para)) + "</p>")
    return "\n".join(out)


def view_sets(report, base):
    """Per split: the capture and, per method, its re-render and error map (one colour scale
    across the methods of a split), from each eval's views/*.npy (plots.load_comparisons)."""
    magma = plt.get_cmap("magma")
    splits = {}
    for m, c, cap, ren, diff in plots.load_comparisons(report["methods"], base):
        s = splits.setdefault(c["split"], {"image": c["image"], "capture": cap, "methods": []})
        s["methods"].append((m["name"], ren, diff, c.get("psnr_db")))
    out = []
    for split, s in splits.items():
        vmax = plots.difference_scale([d for _, _, d, _ in s["methods"]])
        methods = []
        for name, ren, diff, psnr in s["methods"]:
            err = magma(np.nan_to_num(diff / vmax, nan=0.0))[..., :3]
            err[~np.isfinite(diff)] = 0.3
            methods.append({"name": name, "render": png_uri(plots.srgb(ren)), "error": png_uri(err), "psnr": psnr})
        out.append({"split": split, "image": s["image"], "capture": png_uri(plots.srgb(s["capture"])),
                    "methods": methods, "vmax": vmax, "shape": list(s["capture"].shape[:2])})
    return out


STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 24px auto; max-width: 1250px; padding: 0 16px; color: #222; }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 12px; }
th, td { border: 1px solid #ccc; padding: 3px 6px; text-align: left; }
th { background: #f2f2f2; } td.num { text-align: right; }
img.plot { max-width: 100%; } figure { margin: 12px 0; } figcaption { font-size: 12px; color: #666; }
.viewer { border: 1px solid #ccc; padding: 10px; margin: 14px 0; }
.controls { display: flex; flex-wrap: wrap; gap: 12px; align-items: center; margin-bottom: 8px; }
.controls button.on { background: #333; color: #fff; }
.frame { overflow: auto; max-height: 75vh; border: 1px solid #999; background: #555; }
.stack { position: relative; transform-origin: 0 0; }
.stack img { display: block; width: 100%; image-rendering: pixelated; }
.stack img.top { position: absolute; left: 0; top: 0; }
.legend { font-size: 12px; color: #555; }
"""

SCRIPT = """
const viewers = [];
function setup(v) {
  const q = s => v.querySelector(s);
  const st = { method: 0, mode: 'slider', split: 50, flipped: false, zoom: 1 };
  const base = q('img.base'), top = q('img.top'), stack = q('.stack'), data = JSON.parse(q('script.data').textContent);
  const label = q('.label'), slider = q('input.split'), zoom = q('input.zoom');
  function show() {
    const m = data.methods[st.method];
    q('.modes').querySelectorAll('button').forEach(b => b.classList.toggle('on', b.dataset.mode === st.mode));
    q('.methods').querySelectorAll('button').forEach((b, i) => b.classList.toggle('on', i === st.method));
    slider.disabled = st.mode !== 'slider';
    if (st.mode === 'slider') {
      base.src = data.capture; top.src = m.render; top.style.display = '';
      top.style.clipPath = 'inset(0 0 0 ' + st.split + '%)';
      label.textContent = 'left: capture, right: ' + m.name + ' re-render';
    } else if (st.mode === 'flip') {
      base.src = st.flipped ? m.render : data.capture; top.style.display = 'none';
      label.textContent = st.flipped ? m.name + ' re-render' : 'capture';
    } else {
      base.src = m.error; top.style.display = 'none';
      label.textContent = '|capture - ' + m.name + '| (mean of RGB, 0 to ' + data.vmax.toPrecision(3) +
                          '; grey: not scored)';
    }
    stack.style.width = (data.shape[1] * st.zoom * 2) + 'px';
  }
  q('.modes').addEventListener('click', e => {
    if (!e.target.dataset.mode) return;
    if (e.target.dataset.mode === 'flip' && st.mode === 'flip') st.flipped = !st.flipped;
    st.mode = e.target.dataset.mode; show();
  });
  q('.methods').addEventListener('click', e => {
    if (e.target.dataset.index === undefined) return;
    st.method = +e.target.dataset.index; show();
  });
  slider.addEventListener('input', () => { st.split = +slider.value; show(); });
  zoom.addEventListener('input', () => { st.zoom = +zoom.value; show(); });
  show();
  return { v, st, base, top, stack, slider, zoom, data, show };
}
document.querySelectorAll('.viewer').forEach(v => viewers.push(setup(v)));

// report.html#selftest: every image decodes, and each control changes what is shown.
function selftest() {
  const fails = [];
  const imgs = Array.from(document.images);
  imgs.forEach((im, i) => { if (!im.complete || im.naturalWidth === 0) fails.push('image ' + i + ' did not load'); });
  viewers.forEach((w, k) => {
    const click = sel => w.v.querySelector(sel).click();
    const before = w.top.style.clipPath;
    w.slider.value = 20; w.slider.dispatchEvent(new Event('input'));
    if (w.top.style.clipPath === before || !w.top.style.clipPath.includes('20%')) fails.push('viewer ' + k + ': slider');
    click('button[data-mode="flip"]');
    const a = w.base.src; click('button[data-mode="flip"]');
    if (w.base.src === a) fails.push('viewer ' + k + ': flip');
    click('button[data-mode="error"]');
    if (w.base.src !== w.data.methods[w.st.method].error) fails.push('viewer ' + k + ': error map');
    if (w.data.methods.length > 1) {
      const e0 = w.base.src; click('.methods button[data-index="1"]');
      if (w.base.src === e0) fails.push('viewer ' + k + ': method');
      click('.methods button[data-index="0"]');
    }
    const width = w.stack.style.width; w.zoom.value = 4; w.zoom.dispatchEvent(new Event('input'));
    if (w.stack.style.width === width) fails.push('viewer ' + k + ': zoom');
    w.zoom.value = 1; w.zoom.dispatchEvent(new Event('input'));
    click('button[data-mode="slider"]');
  });
  const verdict = fails.length ? 'selftest: FAIL ' + fails.join('; ')
                               : 'selftest: pass (' + imgs.length + ' images, ' + viewers.length + ' viewers)';
  document.getElementById('selftest').textContent = verdict;
  document.title = verdict;
}
if (location.hash === '#selftest') window.addEventListener('load', selftest);
"""


def viewer_html(s):
    data = {"capture": s["capture"], "methods": [{"name": m["name"], "render": m["render"], "error": m["error"]}
                                                  for m in s["methods"]], "vmax": s["vmax"], "shape": s["shape"]}
    methods = "".join(f'<button data-index="{i}">{html.escape(m["name"])}'
                      + (f' ({m["psnr"]:.2f} dB)' if m["psnr"] else "") + "</button>"
                      for i, m in enumerate(s["methods"]))
    return f"""<div class="viewer" id="view-{html.escape(s['split'])}">
<h3>{html.escape(s['split'])} view ({html.escape(s['image'])})</h3>
<div class="controls">
  <span class="modes"><button data-mode="slider">slider</button><button data-mode="flip">flip</button><button data-mode="error">error map</button></span>
  <span class="methods">{methods}</span>
  <label>split <input class="split" type="range" min="0" max="100" value="50"></label>
  <label>zoom <input class="zoom" type="range" min="1" max="8" step="1" value="1"></label>
</div>
<div class="legend label"></div>
<div class="frame"><div class="stack"><img class="base" alt="view"><img class="top" alt="overlay"></div></div>
<script type="application/json" class="data">{json.dumps(data)}</script>
</div>"""


def main():
    report_path = os.path.abspath(sys.argv[1])
    base = os.path.dirname(report_path)
    report = json.load(open(report_path))
    md_path = os.path.join(base, "report.md")
    body = markdown_to_html(open(md_path).read(), base) if os.path.exists(md_path) else ""
    views = view_sets(report, base)
    viewers = "\n".join(viewer_html(s) for s in views)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>cider report</title><style>{STYLE}</style></head>
<body>
{body}
<h2>Views</h2>
<p>Per compared view: the capture against each method's re-render (slider: drag the split; flip:
click again to toggle), or its error map; zoom enlarges the pixels (scroll to pan). Images are
tone-mapped for display (gamma 2.2); the scores use linear values.</p>
{viewers if viewers else "<p>No compared views were written.</p>"}
<pre id="selftest"></pre>
<script>{SCRIPT}</script>
</body></html>
"""
    out = os.path.join(base, "report.html")
    tmp = out + ".partial"
    with open(tmp, "w") as f:
        f.write(page)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out)
    print("report.html")


if __name__ == "__main__":
    main()
