#include "cider/eval/budget.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include <filesystem>

#include "cider/capture.h"
#include "cider/error.h"
#include "cider/eval/metrics.h"
#include "cider/eval/texel_map.h"

namespace cider::eval {
using nlohmann::json;
namespace fs = std::filesystem;

TexelTruth texel_truth(const fit::SamplesFile& f, const Scene& scene) {
  TexelTruth t;
  t.brdf.resize(f.texels.size());
  t.normal = true_normals(f);
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const fit::TexelRecord& r = f.texels[i];
    if (r.surface_id < 0 || size_t(r.surface_id) >= scene.meshes().size())
      throw Error("samples file", "texel " + std::to_string(r.id) + " names surface " + std::to_string(r.surface_id) +
                                      ", which the capture's scene does not have");
    const MaterialField& m = scene.materials()[size_t(scene.meshes()[size_t(r.surface_id)].material)];
    if (m.plastic) t.has_brdf = false;
    else t.brdf[i] = m.at(Vec2(r.uv[0], r.uv[1]));
  }
  return t;
}

TexelFrames::TexelFrames(const fit::SamplesFile& f, const TexelTruth& t, size_t texel)
    : used(texel_frame(f.texels[texel])), truth(Frame::from_normal_tangent(t.normal[texel], used.t)) {}

Vec3 exact_sample(const Reflectance& brdf, const Vec3& wi, const Vec3& wi_t, const Vec3& wo_t) {
  if (!(wi.z > 0) || !(wi_t.z > 0)) return Vec3(0.0);
  return brdf.eval(wi_t, wo_t) * (wi_t.z / wi.z);
}

namespace {
Vec3 dir(const float v[3]) { return {v[0], v[1], v[2]}; }
}  // namespace

fit::SamplesFile perfect_samples(const fit::SamplesFile& f, const TexelTruth& t, const std::string& source) {
  if (!t.has_brdf) throw Error(source, "perfect samples need a BRDF truth; the scene has a subsurface plastic");
  fit::SamplesFile out = f;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const fit::TexelRecord& r = f.texels[i];
    const TexelFrames frames(f, t, i);
    for (uint64_t j = r.first; j < r.first + r.count; ++j) {
      fit::SampleRecord& s = out.samples[j];
      const Vec3 v = exact_sample(t.brdf[i], dir(s.wi), frames.to_true(dir(s.wi)), frames.to_true(dir(s.wo)));
      for (int c = 0; c < 3; ++c) s.rgb[c] = float(v[c]);
      s.sigma = 0;  // exact
    }
  }
  out.version = fit::kSamplesFormatVersion;  // as written: with the sigmas (0)
  out.header["source"] = "cider perfect samples";
  out.header["sigma"] = "0: exact values";
  out.header["reflectance"] =
      "exact: f_true(wi', wo') max(wi'.z, 0) / wi.z at the texel centre (wi', wo' in the true shading frame)";
  out.header["perfect_samples_of"] = source;
  out.header.erase("stats");
  return out;
}

void write_perfect_samples(const std::string& capture_dir, const std::string& samples_in, const std::string& samples_out) {
  const json manifest = load_manifest(capture_dir);
  auto scene = Scene::load_gltf((fs::path(capture_dir) / manifest.at("scene").at("file").get<std::string>()).string());
  const fit::SamplesFile f = fit::read_samples(samples_in);
  fit::write_samples(samples_out, perfect_samples(f, texel_truth(f, *scene), samples_in));
}

const char* to_string(CoverageClass c) {
  return c == CoverageClass::Observed ? "observed" : c == CoverageClass::Weak ? "weakly_observed" : "unobserved";
}

namespace {
// The specular lobes of a true BRDF in ascending sharpness (the order lobes are matched and
// reported in), each with its value at a direction pair (true frame) and its peak: a
// Lafortune BRDF's lobes in ascending n; the microfacet family's specular term, whose
// reference peak is its value at normal incidence (budget.h).
class TrueLobes {
 public:
  explicit TrueLobes(const Reflectance& b) : b_(b) {
    if (b.family == Family::Lafortune) {
      const Lafortune& l = b.lafortune;
      for (int k = 0; k < l.lobe_count; ++k) order_.push_back(k);
      std::stable_sort(order_.begin(), order_.end(), [&](int a, int c) { return l.lobes[a].n < l.lobes[c].n; });
    } else {
      order_.push_back(0);
    }
  }
  size_t size() const { return order_.size(); }
  double peak(size_t i) const {
    if (b_.family == Family::Lafortune) return Lafortune::lobe_peak(b_.lafortune.lobes[order_[i]]);
    const Vec3 n(0, 0, 1);
    return specular(n, n);
  }
  double value(size_t i, const Vec3& wi, const Vec3& wo) const {
    if (b_.family == Family::Lafortune) return Lafortune::lobe_value(b_.lafortune.lobes[order_[i]], wi, wo);
    return specular(wi, wo);
  }

 private:
  double specular(const Vec3& wi, const Vec3& wo) const {
    const Vec3 s = b_.microfacet.eval(wi, wo) - b_.microfacet.rho_d / std::numbers::pi;
    return (s.x + s.y + s.z) / 3;
  }
  const Reflectance& b_;
  std::vector<int> order_;
};
}  // namespace

std::vector<TexelCoverage> coverage(const fit::SamplesFile& f, const TexelTruth& t) {
  std::vector<TexelCoverage> out(f.texels.size());
  if (!t.has_brdf) return out;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const fit::TexelRecord& r = f.texels[i];
    const TrueLobes lobes(t.brdf[i]);
    const TexelFrames frames(f, t, i);
    TexelCoverage& c = out[i];
    for (size_t k = 0; k < lobes.size(); ++k) {
      const double peak = lobes.peak(k);
      double best = 0;
      for (uint64_t j = r.first; j < r.first + r.count; ++j) {
        const fit::SampleRecord& s = f.samples[j];
        const Vec3 wi = frames.to_true(dir(s.wi)), wo = frames.to_true(dir(s.wo));
        if (wi.z > 0 && wo.z > 0) best = std::max(best, lobes.value(k, wi, wo));
      }
      c.lobe.push_back(peak > 0 ? std::min(1.0, best / peak) : 1.0);
      c.min_fraction = std::min(c.min_fraction, c.lobe.back());
    }
    c.cls = c.min_fraction >= kObservedFraction ? CoverageClass::Observed
            : c.min_fraction < kUnobservedFraction ? CoverageClass::Unobserved
                                                   : CoverageClass::Weak;
  }
  return out;
}

namespace {
// The (sigma, error) pairs in bins of sigma's quantile: per bin the RMS error against the RMS
// sigma. The bins split off the largest sigmas finely: the highlight samples live there.
json sigma_calibration(std::vector<std::pair<double, double>> v) {
  std::sort(v.begin(), v.end());
  const double edges[] = {0, 0.5, 0.9, 0.99, 1};
  json bins = json::array();
  for (int b = 0; b < 4; ++b) {
    const size_t lo = size_t(edges[b] * double(v.size())), hi = size_t(edges[b + 1] * double(v.size()));
    double ss = 0, se = 0;
    for (size_t k = lo; k < hi; ++k) {
      ss += v[k].first * v[k].first;
      se += v[k].second * v[k].second;
    }
    const double n = double(hi - lo);
    json bin = {{"quantiles", {edges[b], edges[b + 1]}}, {"samples", hi - lo}};
    bin["rms_sigma"] = hi > lo ? json(std::sqrt(ss / n)) : json(nullptr);
    bin["rms_error"] = hi > lo ? json(std::sqrt(se / n)) : json(nullptr);
    bin["ratio"] = hi > lo && ss > 0 ? json(std::sqrt(se / ss)) : json(nullptr);
    bins.push_back(bin);
  }
  return {{"definition", "samples in bins of their sigma's quantile; per bin RMS error of the channels' mean / RMS sigma"},
          {"bins", bins}};
}
}  // namespace

SampleErrors sample_errors(const fit::SamplesFile& f, const TexelTruth& t) {
  SampleErrors out;
  out.texel_relative_rmse.assign(f.texels.size(), std::nan(""));
  if (!t.has_brdf) {
    out.summary = {{"scored", false}, {"note", "the scene's material is a subsurface plastic, not a BRDF: no exact samples"}};
    return out;
  }
  std::vector<double> rel_all, rel_high;
  std::vector<std::pair<double, double>> sigma_error;  // (sigma, error of the channels' mean)
  double se_all = 0, se_high = 0, ref_all = 0;
  size_t n_all = 0, n_high = 0, n_zero = 0;
  for (size_t i = 0; i < f.texels.size(); ++i) {
    const fit::TexelRecord& r = f.texels[i];
    if (r.count == 0) continue;
    const Reflectance& b = t.brdf[i];
    const TrueLobes lobes(b);
    const TexelFrames frames(f, t, i);
    const bool has_lobe = lobes.size() > 0;
    const size_t sharp = has_lobe ? lobes.size() - 1 : 0;  // the sharpest
    const double half_peak = has_lobe ? 0.5 * lobes.peak(sharp) : 0.0;
    double se = 0, ref = 0;
    for (uint64_t j = r.first; j < r.first + r.count; ++j) {
      const fit::SampleRecord& s = f.samples[j];
      const Vec3 wi = dir(s.wi), wi_t = frames.to_true(wi), wo_t = frames.to_true(dir(s.wo));
      const Vec3 exact = exact_sample(b, wi, wi_t, wo_t);
      const Vec3 d = Vec3(s.rgb[0], s.rgb[1], s.rgb[2]) - exact;
      const double e2 = glm::dot(d, d), r2 = glm::dot(exact, exact);
      if (f.has_sigma()) sigma_error.push_back({s.sigma, (d.x + d.y + d.z) / 3});
      se += e2;
      ref += r2;
      ++n_all;
      const bool high = has_lobe && half_peak > 0 && wi_t.z > 0 && wo_t.z > 0 && lobes.value(sharp, wi_t, wo_t) >= half_peak;
      if (high) {
        ++n_high;
        se_high += e2;
      }
      if (r2 > 0) {
        rel_all.push_back(std::sqrt(e2 / r2));
        if (high) rel_high.push_back(rel_all.back());
      } else {
        ++n_zero;
      }
    }
    se_all += se;
    ref_all += ref;
    out.texel_relative_rmse[i] = ref > 0 ? std::sqrt(se / ref) : std::sqrt(se);
  }
  auto dist = [](std::vector<double> v) {
    json j = Distribution::of(v).to_json();
    std::sort(v.begin(), v.end());
    j["p99"] = v.empty() ? json(nullptr) : json(percentile(v, 0.99));
    return j;
  };
  std::vector<double> texel_rel;
  for (double v : out.texel_relative_rmse)
    if (std::isfinite(v)) texel_rel.push_back(v);
  out.summary = {
      {"scored", true},
      {"exact_value", "f_true(wi', wo') max(wi'.z, 0) / wi.z at the texel centre, wi', wo' in the true shading frame"},
      {"samples", n_all},
      {"samples_with_zero_exact_value", n_zero},
      {"relative_error", dist(rel_all)},
      {"relative_rmse", ref_all > 0 ? json(std::sqrt(se_all / ref_all)) : json(nullptr)},
      {"texel_relative_rmse", Distribution::of(texel_rel).to_json()},
      {"highlight",
       {{"definition", "the sharpest true lobe at least half its peak at the sample's directions"},
        {"samples", n_high},
        {"share_of_samples", n_all ? json(double(n_high) / double(n_all)) : json(nullptr)},
        {"share_of_squared_error", se_all > 0 ? json(se_high / se_all) : json(nullptr)},
        {"relative_error", dist(rel_high)}}}};
  if (f.has_sigma()) out.summary["sigma_calibration"] = sigma_calibration(std::move(sigma_error));
  return out;
}

}  // namespace cider::eval
