#pragma once
// How the fitter handles one reflectance family: the specular part of the search vector
// (after rho_d, before the normal offset: lobe k's slot at ModelSpec::lobe_offset(k), 4
// variables per lobe), with its box, packing, LM start and texels.csv columns. rho_d, the
// normal offset and the irradiance ratio are laid out alike for every family (model.h).
// families.cpp registers one row per cider::Family; the family's objective is selected in
// Objective's constructor.
#include <string>
#include <vector>

#include "cider/fit/model.h"

namespace cider::fit {

struct FamilyModel {
  Family family;
  std::string (*describe)(const ModelSpec&);                       // e.g. "2 lobes"
  void (*validate)(const ModelSpec&, const std::string& source);  // the spec's lobe count
  void (*bounds)(const ModelSpec&, const Bounds&, std::vector<double>& lo, std::vector<double>& hi);
  void (*unpack)(const ModelSpec&, const double* x, Params&);  // x: the whole search vector
  void (*pack)(const ModelSpec&, const Params&, double* x);
  std::vector<std::string> (*columns)(const ModelSpec&);
  std::vector<double> (*values)(const ModelSpec&, const Params&);  // in the order of columns
  void (*set_values)(const ModelSpec&, const double* v, Params&);
  void (*initial_guess)(const TexelData&, const ModelSpec&, Params&);  // given p.rho_d
};
const FamilyModel& family_model(Family f);

// Each family's row, built in its own file (lafortune_model.cpp, microfacet_model.cpp).
const FamilyModel& lafortune_family();
const FamilyModel& microfacet_family();

namespace lafortune_model {
// Is the lobe at l (Cx, Cy, Cz, ln n) beyond the peak bound, so that unpack clamps it?
bool beyond_peak(const ModelSpec& m, const double* l);
}  // namespace lafortune_model

}  // namespace cider::fit
