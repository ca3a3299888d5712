"""cider from Python: captures, samples and fits as numpy arrays, the BRDF models on arrays of
directions, and every stage with the command-line tool's own options (docs/python.md).

    import cider
    out = cider.run(cider.data_dir() + "/scenes/figurine.gltf", "out/demo", methods="lm,cider:fast")
    fit = cider.load_fit(out + "/fit-cider-fast")
"""
import json
import os

import numpy as np

from . import _cider
from ._cider import Error, read_exr

__all__ = ["Error", "__version__", "data_dir", "read_exr", "Capture", "load_capture", "Samples", "load_samples",
           "Fit", "load_fit", "brdf", "cli", "render", "calibrate", "resample", "fit", "evaluate", "run", "sweep"]

__version__ = _cider.version()


def data_dir():
    """The folder of the bundled scenes, rigs and sweeps (as `cider --data-dir`)."""
    return _cider.data_dir()


class Capture:
    """A capture folder (docs/capture-format.md). `manifest` is manifest.json; images and truth
    layers are read when asked for, as float32 arrays of shape (height, width, channels)."""

    def __init__(self, folder):
        self.folder = os.fspath(folder)
        path = os.path.join(self.folder, "manifest.json")
        try:
            with open(path) as f:
                self.manifest = json.load(f)
        except OSError as e:
            raise Error(f"{path}: cannot read the capture's manifest ({e.strerror})") from None
        except json.JSONDecodeError as e:
            raise Error(f"{path}: not JSON ({e})") from None
        if self.manifest.get("format") != "cider-capture":
            raise Error(f"{path}: not a cider capture manifest")
        self.captures = self.manifest["captures"]
        self.views = self.manifest["views"]

    def image(self, index):
        """Capture `index` (manifest "captures"[index]): linear RGB radiance, (H, W, 3)."""
        pixels, channels = read_exr(os.path.join(self.folder, self.captures[index]["image"]))
        return pixels[..., [channels.index(c) for c in "RGB"]]

    def truth(self, view):
        """View `view`'s ground-truth layers as a dict of (H, W) or (H, W, 3) arrays: Z,
        distance, P (world position), N (shading normal), mask, surface_id, prim_id, uv."""
        pixels, channels = read_exr(os.path.join(self.folder, self.views[view]["truth"]))
        layers = {}
        for name in channels:
            base = name.split(".")[0]
            layers.setdefault(base, []).append(channels.index(name))
        return {k: pixels[..., v[0]] if len(v) == 1 else pixels[..., v] for k, v in layers.items()}

    def __len__(self):
        return len(self.captures)


def load_capture(folder):
    return Capture(folder)


class Samples:
    """A samples file (docs/samples-format.md): per texel `texel_id`, `first`, `count`,
    `surface_id`, `uv`, `position`, `normal`, `tangent`; per sample `wi`, `wo` (the texel's
    tangent frame), `rgb` (reflectance, 1/sr), `capture`, `sigma` (NaN in versions 1-2)."""

    def __init__(self, path):
        d = _cider.read_samples(os.fspath(path))
        self.header = json.loads(d.pop("header"))
        self.version = d.pop("version")
        self.__dict__.update(d)

    def __len__(self):
        return len(self.texel_id)

    def texel(self, i):
        """Texel i's samples: a dict of the per-sample arrays, sliced."""
        s = slice(int(self.first[i]), int(self.first[i]) + int(self.count[i]))
        return {k: getattr(self, k)[s] for k in ("wi", "wo", "rgb", "capture", "sigma")}


def load_samples(path):
    return Samples(path)


class Fit:
    """A finished fit folder: `info` (fit.json), `family`, and per texel `texel_id`, `status`,
    `samples`, `lobe_count`, `normals`, `rho_d` (T, 3), `lobes` (T, 3, 4: cx, cy, cz, n; NaN
    where a texel has fewer), `f0`, `alpha` (microfacet), `normal_offset` (T, 2), `objective`,
    `rms`, `evaluations`, `seconds` (NaN where a texel was not fitted)."""

    def __init__(self, folder):
        d = _cider.read_fit(os.fspath(folder))
        self.info = json.loads(d.pop("info"))
        self.__dict__.update(d)

    def __len__(self):
        return len(self.texel_id)

    def params(self, i):
        """Texel i's fitted BRDF as a dict for brdf()."""
        if np.isnan(self.rho_d[i]).any():
            raise Error(f"texel {int(self.texel_id[i])}: not fitted ({self.status[i]})")
        p = {"family": self.family, "rho_d": self.rho_d[i].tolist(), "normal_offset": self.normal_offset[i].tolist()}
        if self.family == "microfacet":
            p.update(f0=self.f0[i].tolist(), alpha=float(self.alpha[i]))
        else:
            p["lobes"] = self.lobes[i, : self.lobe_count[i]].tolist()
        return p


def load_fit(folder):
    return Fit(folder)


def brdf(params, wi, wo):
    """f_r (1/sr, RGB) of one BRDF at N direction pairs: wi, wo arrays (N, 3) of unit vectors in
    the tangent frame (z the given normal). params: {"family": "lafortune", "rho_d": (r, g, b),
    "lobes": [(cx, cy, cz, n), ...]} or {"family": "microfacet", "rho_d", "f0", "alpha"};
    optional "normal_offset": (a, b), the fitted normal's tangent-plane offset (Fit.params)."""
    family = params.get("family", "lafortune")
    return _cider.eval_brdf(family, list(params["rho_d"]), [list(l) for l in params.get("lobes", [])],
                            list(params.get("f0", [])), float(params.get("alpha", float("nan"))),
                            list(params.get("normal_offset", [])), np.asarray(wi, float), np.asarray(wo, float))


def _arguments(options):
    """Keyword options as the tool's: key_name=v -> --key-name v; True -> --key-name; False or
    None -> left out; a list or tuple -> --key-name v1 v2 ..."""
    out = []
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if value is None or value is False:
            continue
        if value is True:
            out.append(flag)
        elif isinstance(value, (list, tuple)):
            out += [flag] + [str(v) for v in value]
        else:
            out += [flag, str(value)]
    return out


def cli(*args):
    """Runs one cider command line in this process, e.g. cli("fit", "S.bin", "--out", "F");
    raises cider.Error (naming the file and the problem) where the tool would exit 1."""
    code = _cider.cli([os.fspath(a) for a in args])
    if code != 0:
        raise Error(f"cider {' '.join(map(str, args))}: exit status {code}")
    return code


def _stage(name, positional, out, options):
    threads = options.pop("threads", None)  # the tool's global option goes before the command
    args = (["--threads", str(threads)] if threads else []) + [name] + [os.fspath(p) for p in positional]
    if out is not None:
        args += ["--out", os.fspath(out)]
    cli(*args, *_arguments(options))
    return None if out is None else os.fspath(out)


def render(scene, out, **options):
    """cider render SCENE --out OUT [options]; returns OUT."""
    return _stage("render", [scene], out, options)


def calibrate(capture, **options):
    """cider calibrate CAPTURE [options]."""
    _stage("calibrate", [capture], None, options)
    return os.fspath(capture)


def resample(capture, out, **options):
    """cider resample CAPTURE --out OUT [options]; returns OUT (a samples file)."""
    return _stage("resample", [capture], out, options)


def fit(samples, out, **options):
    """cider fit SAMPLES --out OUT [options], e.g. method="cider", preset="fast"; returns OUT."""
    return _stage("fit", [samples], out, options)


def evaluate(capture, fit_dir, out, **options):
    """cider eval CAPTURE FIT --out OUT [options]; returns OUT."""
    return _stage("eval", [capture, fit_dir], out, options)


def run(scene, out, **options):
    """cider run SCENE --out OUT [options], e.g. methods="lm,cider:fast", atlas=32; returns OUT."""
    return _stage("run", [scene], out, options)


def sweep(config, out, **options):
    """cider sweep CONFIG --out OUT [options]; returns OUT."""
    return _stage("sweep", [config], out, options)
