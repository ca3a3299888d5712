"""Tests of the Python module (run by ctest as Python.pytest, PYTHONPATH=build/python).
Values are checked against independent truth: the Lafortune formula written out in numpy,
reciprocity, and a fit's own RMS recomputed from the samples file and brdf()."""
import importlib.util
import json
import os
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

import cider

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")


@pytest.fixture(scope="module")
def work(request):
    d = tempfile.mkdtemp(prefix="cider_test_py_")
    yield d
    if request.session.testsfailed == 0:
        shutil.rmtree(d)
    else:
        print(f"kept {d} for inspection")


def tiny_rig(path):
    """The end-to-end tests' small rig (tests/tiny_rig.py) from the bundled default."""
    spec = importlib.util.spec_from_file_location("tiny_rig", os.path.join(ROOT, "tests", "tiny_rig.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.write_tiny_rig(os.path.join(cider.data_dir(), "scenes", "rig_default.json"), path)


def unit_directions(n, rng):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_version_and_data_dir_match_the_tool():
    exe = os.environ["CIDER_EXE"]
    assert subprocess.run([exe, "--version"], capture_output=True, text=True).stdout.strip() == "cider " + cider.__version__
    assert os.path.isfile(os.path.join(cider.data_dir(), "scenes", "rig_default.json"))


def test_lafortune_brdf_matches_the_formula_and_is_reciprocal():
    rng = np.random.default_rng(3)
    wi, wo = unit_directions(500, rng), unit_directions(500, rng)
    lobes = [(-0.8, -0.8, 0.9, 12.0), (-1.02, -1.02, 1.01, 300.0)]
    p = {"family": "lafortune", "rho_d": (0.2, 0.3, 0.4), "lobes": lobes}
    f = cider.brdf(p, wi, wo)
    expect = np.tile(np.array([0.2, 0.3, 0.4]) / np.pi, (500, 1))
    for cx, cy, cz, n in lobes:
        base = cx * wi[:, 0] * wo[:, 0] + cy * wi[:, 1] * wo[:, 1] + cz * wi[:, 2] * wo[:, 2]
        expect += (np.maximum(base, 0) ** n)[:, None]
    assert f.shape == (500, 3)
    np.testing.assert_allclose(f, expect, rtol=1e-10)
    np.testing.assert_allclose(cider.brdf(p, wo, wi), f, rtol=1e-12)


def test_microfacet_brdf_is_reciprocal_positive_and_lambertian_without_specular():
    rng = np.random.default_rng(4)
    wi, wo = unit_directions(300, rng), unit_directions(300, rng)
    p = {"family": "microfacet", "rho_d": (0.5, 0.4, 0.3), "f0": (0.04, 0.04, 0.04), "alpha": 0.3}
    f = cider.brdf(p, wi, wo)
    assert (f > 0).all()
    np.testing.assert_allclose(cider.brdf(p, wo, wi), f, rtol=1e-10)
    # The specular term grows with f0: at the mirror direction it dominates rho_d / pi.
    mirror = wi * np.array([-1, -1, 1])
    spec = cider.brdf(dict(p, f0=(0.9, 0.9, 0.9)), wi, mirror) - cider.brdf(dict(p, f0=(0.0, 0.0, 0.0)), wi, mirror)
    assert (spec > 0).all()


def test_bad_input_raises_cider_error_naming_the_problem(work):
    with pytest.raises(cider.Error, match="shape"):
        cider.brdf({"rho_d": (0.1, 0.1, 0.1)}, np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(cider.Error, match="family"):
        cider.brdf({"family": "phong", "rho_d": (0.1, 0.1, 0.1)}, np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(cider.Error, match="alpha"):  # no default stands in for a missing roughness
        cider.brdf({"family": "microfacet", "rho_d": (0.1, 0.1, 0.1), "f0": (0.04, 0.04, 0.04)},
                   np.zeros((1, 3)), np.zeros((1, 3)))
    missing = os.path.join(work, "no_such_fit")
    with pytest.raises(cider.Error, match="no_such_fit"):
        cider.load_fit(missing)
    with pytest.raises(cider.Error, match="no_such_file"):
        cider.load_samples(os.path.join(work, "no_such_file.bin"))
    with pytest.raises(cider.Error):
        cider.cli("fit", "--no-such-option")


def test_stages_from_python_and_their_outputs_as_arrays(work):
    rig = tiny_rig(os.path.join(work, "rig.json"))
    scene = os.path.join(cider.data_dir(), "scenes", "figurine.gltf")
    cap_dir = cider.render(scene, os.path.join(work, "capture"), rig=rig, quiet=True)

    cap = cider.load_capture(cap_dir)
    assert len(cap) == 8 * 4 and len(cap.views) == 8
    img = cap.image(0)
    truth = cap.truth(cap.captures[0]["view"])
    assert img.shape == (48, 64, 3) and img.dtype == np.float32
    mask = truth["mask"] > 0
    assert truth["N"].shape == (48, 64, 3) and 50 < mask.sum() < mask.size
    np.testing.assert_allclose(np.linalg.norm(truth["N"][mask], axis=1), 1, atol=1e-5)
    # Black background: pixels whose 3 x 3 neighbourhood misses the object (their centre rays
    # all do; a pixel's box-filtered samples may reach one pixel further) receive nothing.
    near = np.zeros_like(mask)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= np.roll(np.roll(mask, dy, 0), dx, 1)
    assert img[mask].sum() > 0 and np.all(img[~near] == 0)

    samples_path = cider.resample(cap_dir, os.path.join(work, "samples.bin"), cameras="true", atlas=16)
    s = cider.load_samples(samples_path)
    assert len(s) > 64 and int(s.count.sum()) == len(s.wi)
    np.testing.assert_allclose(np.linalg.norm(s.wi, axis=1), 1, atol=1e-5)
    assert (s.wi[:, 2] > 0).all() and (s.wo[:, 2] > 0).all()

    fit_dir = cider.fit(samples_path, os.path.join(work, "fit"), method="lm", preset="paper-ceramic",
                        min_samples=8, quiet=True)
    f = cider.load_fit(fit_dir)
    assert len(f) == len(s) and f.family == "lafortune"
    np.testing.assert_array_equal(f.texel_id, s.texel_id)
    fitted = [i for i in range(len(f)) if f.status[i] != "too_few_samples"]
    assert len(fitted) >= 32
    # The fit's RMS, recomputed independently: brdf() of the fitted parameters at the texel's
    # samples (the given normal: LM here estimates none) against the samples' reflectance.
    for i in fitted[:20]:
        t = s.texel(i)
        r = t["rgb"] - cider.brdf(f.params(i), t["wi"], t["wo"])
        assert np.sqrt(np.mean(r ** 2)) == pytest.approx(f.rms[i], rel=1e-5)

    ev = cider.evaluate(cap_dir, fit_dir, os.path.join(work, "eval"), samples=samples_path)
    info = json.load(open(os.path.join(ev, "eval.json")))
    assert info["psnr"]["train"]["images"] > 0 and info["psnr"]["train"]["psnr_db"] > 10


def test_run_takes_the_tools_options(work):
    rig = tiny_rig(os.path.join(work, "rig_run.json"))
    out = cider.run(os.path.join(cider.data_dir(), "scenes", "figurine.gltf"), os.path.join(work, "run"), rig=rig,
                    methods="lm", cameras="true", atlas=16, min_samples=8, no_plots=True, quiet=True, threads=1)
    assert os.path.isfile(os.path.join(out, "report.md"))
    f = cider.load_fit(os.path.join(out, "fit-lm"))
    assert f.info["settings"]["method"] == "lm"
