// cider._cider: the C++ half of the Python module (python/cider/__init__.py is the rest,
// docs/python.md). Files are read by the same readers the tool uses, into numpy arrays; stages
// run through the tool's own command line (cider/cli.h), so they take exactly its options.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "cider/cli.h"
#include "cider/data_files.h"
#include "cider/error.h"
#include "cider/fit/model.h"
#include "cider/fit/samples_file.h"
#include "cider/fit/surface.h"
#include "cider/format.h"
#include "cider/image_io.h"
#include "cider/reflectance.h"

namespace py = pybind11;
using namespace cider;

namespace {

template <class T>
py::array_t<T> array(std::vector<py::ssize_t> shape) {
  return py::array_t<T>(shape);
}

py::tuple read_exr_array(const std::string& path) {
  ExrImage img;
  {
    py::gil_scoped_release unlocked;
    img = read_exr(path);
  }
  const py::ssize_t c = py::ssize_t(img.channels.size());
  auto a = array<float>({img.height, img.width, c});
  std::copy(img.pixels.begin(), img.pixels.end(), a.mutable_data());
  return py::make_tuple(a, img.channels);
}

py::dict read_samples_arrays(const std::string& path) {
  fit::SamplesFile f;
  {
    py::gil_scoped_release unlocked;
    f = fit::read_samples(path);
  }
  const py::ssize_t t = py::ssize_t(f.texels.size()), s = py::ssize_t(f.samples.size());
  auto id = array<uint64_t>({t}), first = array<uint64_t>({t});
  auto count = array<uint32_t>({t});
  auto surface = array<int32_t>({t});
  auto uv = array<float>({t, 2}), pos = array<float>({t, 3}), nrm = array<float>({t, 3}), tan = array<float>({t, 3});
  for (py::ssize_t i = 0; i < t; ++i) {
    const fit::TexelRecord& r = f.texels[size_t(i)];
    id.mutable_at(i) = r.id;
    first.mutable_at(i) = r.first;
    count.mutable_at(i) = r.count;
    surface.mutable_at(i) = r.surface_id;
    for (int k = 0; k < 2; ++k) uv.mutable_at(i, k) = r.uv[k];
    for (int k = 0; k < 3; ++k) {
      pos.mutable_at(i, k) = r.position[k];
      nrm.mutable_at(i, k) = r.normal[k];
      tan.mutable_at(i, k) = r.tangent[k];
    }
  }
  auto wi = array<float>({s, 3}), wo = array<float>({s, 3}), rgb = array<float>({s, 3});
  auto capture = array<uint32_t>({s});
  auto sigma = array<float>({s});
  for (py::ssize_t j = 0; j < s; ++j) {
    const fit::SampleRecord& r = f.samples[size_t(j)];
    for (int k = 0; k < 3; ++k) {
      wi.mutable_at(j, k) = r.wi[k];
      wo.mutable_at(j, k) = r.wo[k];
      rgb.mutable_at(j, k) = r.rgb[k];
    }
    capture.mutable_at(j) = r.capture;
    sigma.mutable_at(j) = f.has_sigma() ? r.sigma : std::numeric_limits<float>::quiet_NaN();
  }
  py::dict d;
  d["header"] = f.header.dump();
  d["version"] = f.version;
  d["texel_id"] = id;
  d["first"] = first;
  d["count"] = count;
  d["surface_id"] = surface;
  d["uv"] = uv;
  d["position"] = pos;
  d["normal"] = nrm;
  d["tangent"] = tan;
  d["wi"] = wi;
  d["wo"] = wo;
  d["rgb"] = rgb;
  d["capture"] = capture;
  d["sigma"] = sigma;
  return d;
}

py::dict read_fit_arrays(const std::string& dir) {
  fit::SurfaceFit f;
  {
    py::gil_scoped_release unlocked;
    f = fit::read_surface_fit(dir);
  }
  const py::ssize_t t = py::ssize_t(f.texels.size()), kmax = Lafortune::kMaxModelLobes;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  auto id = array<uint64_t>({t});
  auto samples = array<uint64_t>({t});
  auto lobes = array<int32_t>({t});
  auto normals = array<bool>({t});
  auto rho = array<double>({t, 3}), f0 = array<double>({t, 3}), alpha = array<double>({t});
  auto lobe = array<double>({t, kmax, 4}), offset = array<double>({t, 2});
  auto objective = array<double>({t}), rms = array<double>({t}), seconds = array<double>({t});
  auto evaluations = array<uint64_t>({t});
  std::vector<std::string> status(static_cast<size_t>(t));
  for (py::ssize_t i = 0; i < t; ++i) {
    const fit::TexelFit& x = f.texels[size_t(i)];
    const fit::Params& p = x.params;
    id.mutable_at(i) = x.id;
    status[size_t(i)] = fit::to_string(x.status);
    samples.mutable_at(i) = x.samples;
    lobes.mutable_at(i) = p.family == Family::Lafortune ? p.lobe_count : 0;
    normals.mutable_at(i) = x.normals;
    const bool fitted = fit::has_fit(x.status);
    for (int k = 0; k < 3; ++k) {
      rho.mutable_at(i, k) = fitted ? p.rho_d[k] : nan;
      f0.mutable_at(i, k) = fitted && p.family == Family::Microfacet ? p.f0[k] : nan;
    }
    alpha.mutable_at(i) = fitted && p.family == Family::Microfacet ? p.alpha : nan;
    for (py::ssize_t k = 0; k < kmax; ++k) {
      const bool has = fitted && p.family == Family::Lafortune && k < p.lobe_count;
      const LafortuneLobe& l = p.lobes[size_t(k)];
      const double v[4] = {l.cx, l.cy, l.cz, l.n};
      for (int q = 0; q < 4; ++q) lobe.mutable_at(i, k, q) = has ? v[q] : nan;
    }
    offset.mutable_at(i, 0) = fitted ? p.normal_a : nan;
    offset.mutable_at(i, 1) = fitted ? p.normal_b : nan;
    objective.mutable_at(i) = fitted ? x.objective : nan;
    rms.mutable_at(i) = fitted ? x.rms : nan;
    evaluations.mutable_at(i) = x.run.evaluations;
    seconds.mutable_at(i) = x.run.seconds;
  }
  py::dict d;
  d["info"] = f.info.dump();
  d["family"] = to_string(f.model.family);
  d["texel_id"] = id;
  d["status"] = status;
  d["samples"] = samples;
  d["lobe_count"] = lobes;
  d["normals"] = normals;
  d["rho_d"] = rho;
  d["lobes"] = lobe;
  d["f0"] = f0;
  d["alpha"] = alpha;
  d["normal_offset"] = offset;
  d["objective"] = objective;
  d["rms"] = rms;
  d["evaluations"] = evaluations;
  d["seconds"] = seconds;
  return d;
}

// One parameter set from the Python layer's dict (cider.brdf documents the keys).
fit::Params params_from(const std::string& family, const std::vector<double>& rho_d,
                        const std::vector<std::vector<double>>& lobes, const std::vector<double>& f0, double alpha,
                        const std::vector<double>& normal_offset) {
  fit::Params p;
  p.family = parse_family(family, "brdf(): family");
  if (rho_d.size() != 3) throw Error("brdf(): rho_d", "expected 3 numbers (r, g, b)");
  p.rho_d = Vec3(rho_d[0], rho_d[1], rho_d[2]);
  if (p.family == Family::Lafortune) {
    if (lobes.size() > size_t(Lafortune::kMaxModelLobes))
      throw Error("brdf(): lobes", "at most " + std::to_string(Lafortune::kMaxModelLobes) + " lobes");
    p.lobe_count = int(lobes.size());
    for (size_t k = 0; k < lobes.size(); ++k) {
      if (lobes[k].size() != 4) throw Error("brdf(): lobes", "each lobe is (cx, cy, cz, n)");
      if (!(lobes[k][3] > 0)) throw Error("brdf(): lobes", "exponent n must be positive");
      p.lobes[k] = {lobes[k][0], lobes[k][1], lobes[k][2], lobes[k][3]};
    }
  } else {
    if (f0.size() != 3) throw Error("brdf(): f0", "expected 3 numbers (r, g, b)");
    p.f0 = Vec3(f0[0], f0[1], f0[2]);
    if (!(alpha > 0 && alpha <= 1)) throw Error("brdf(): alpha", "expected 0 < alpha <= 1");
    p.alpha = alpha;
  }
  if (!normal_offset.empty()) {
    if (normal_offset.size() != 2) throw Error("brdf(): normal_offset", "expected (a, b)");
    p.normal_a = normal_offset[0];
    p.normal_b = normal_offset[1];
  }
  return p;
}

py::array_t<double> eval_brdf_arrays(const std::string& family, const std::vector<double>& rho_d,
                                     const std::vector<std::vector<double>>& lobes, const std::vector<double>& f0,
                                     double alpha, const std::vector<double>& normal_offset,
                                     py::array_t<double, py::array::c_style | py::array::forcecast> wi,
                                     py::array_t<double, py::array::c_style | py::array::forcecast> wo) {
  const fit::Params p = params_from(family, rho_d, lobes, f0, alpha, normal_offset);
  if (wi.ndim() != 2 || wi.shape(1) != 3 || wo.ndim() != 2 || wo.shape(1) != 3 || wi.shape(0) != wo.shape(0))
    throw Error("brdf(): wi, wo", "expected two arrays of shape (N, 3)");
  const py::ssize_t n = wi.shape(0);
  auto out = array<double>({n, 3});
  const double *a = wi.data(), *b = wo.data();
  double* o = out.mutable_data();
  for (py::ssize_t i = 0; i < n; ++i) {
    const std::array<double, 3> f = fit::eval_brdf(p, a + 3 * i, b + 3 * i);
    for (int k = 0; k < 3; ++k) o[3 * i + k] = f[k];
  }
  return out;
}

}  // namespace

PYBIND11_MODULE(_cider, m) {
  m.doc() = "cider's readers, BRDF models and command line (docs/python.md)";
  static py::exception<Error> error(m, "Error", PyExc_RuntimeError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const Error& e) {
      error(e.what());
    }
  });
  m.def("version", [] { return std::string(tool_version()); });
  m.def("data_dir", [] { return data_dir().string(); });
  m.def(
      "cli",
      [](const std::vector<std::string>& args) {
        const cli::RunContext context{tool_executable(), true};
        py::gil_scoped_release unlocked;  // the stages run on TBB's threads, not Python's
        return cli::run(args, context);
      },
      py::arg("args"));
  m.def("read_exr", &read_exr_array, py::arg("path"));
  m.def("read_samples", &read_samples_arrays, py::arg("path"));
  m.def("read_fit", &read_fit_arrays, py::arg("dir"));
  m.def("eval_brdf", &eval_brdf_arrays, py::arg("family"), py::arg("rho_d"), py::arg("lobes"), py::arg("f0"),
        py::arg("alpha"), py::arg("normal_offset"), py::arg("wi"), py::arg("wo"));
}
