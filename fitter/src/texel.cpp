#include <cmath>
#include <string>

#include "cider/error.h"
#include "cider/fit/texel.h"

namespace cider::fit {

void TexelData::reserve(size_t n) {
  for (auto* v : {&wix, &wiy, &wiz, &wox, &woy, &woz, &r, &g, &b}) v->reserve(n);
}

void TexelData::add(const double wi[3], const double wo[3], const double rgb[3]) {
  wix.push_back(wi[0]); wiy.push_back(wi[1]); wiz.push_back(wi[2]);
  wox.push_back(wo[0]); woy.push_back(wo[1]); woz.push_back(wo[2]);
  r.push_back(rgb[0]); g.push_back(rgb[1]); b.push_back(rgb[2]);
}

void TexelData::mean_rgb(double out[3]) const {
  out[0] = out[1] = out[2] = 0;
  if (size() == 0) return;
  for (size_t j = 0; j < size(); ++j) {
    out[0] += r[j];
    out[1] += g[j];
    out[2] += b[j];
  }
  for (int c = 0; c < 3; ++c) out[c] /= double(size());
}

void TexelData::validate(const std::string& source) const {
  if (!sigma.empty() && sigma.size() != size())
    throw Error(source, "texel " + std::to_string(id) + ": " + std::to_string(sigma.size()) + " sigmas for " +
                            std::to_string(size()) + " samples");
  if (!weight.empty() && weight.size() != size())
    throw Error(source, "texel " + std::to_string(id) + ": " + std::to_string(weight.size()) + " weights for " +
                            std::to_string(size()) + " samples");
  for (size_t j = 0; j < size(); ++j) {
    auto where = [&] { return "texel " + std::to_string(id) + " sample " + std::to_string(j) + ": "; };
    const double v[9] = {wix[j], wiy[j], wiz[j], wox[j], woy[j], woz[j], r[j], g[j], b[j]};
    for (double x : v)
      if (!std::isfinite(x)) throw Error(source, where() + "NaN or Inf");
    double li = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    double lo = std::sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5]);
    if (std::abs(li - 1) > 1e-3 || std::abs(lo - 1) > 1e-3)
      throw Error(source, where() + "direction is not a unit vector (|wi| = " + fmt(li) + ", |wo| = " + fmt(lo) + ")");
    if (!sigma.empty() && !(std::isfinite(sigma[j]) && sigma[j] >= 0))
      throw Error(source, where() + "sigma " + fmt(sigma[j]) + " is not a finite value >= 0");
    if (!weight.empty() && !(std::isfinite(weight[j]) && weight[j] >= 0))
      throw Error(source, where() + "weight " + fmt(weight[j]) + " is not a finite value >= 0");
  }
}

}  // namespace cider::fit
