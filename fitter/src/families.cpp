// The fitter's reflectance families, one row per cider::Family (family_model.h).
#include "family_model.h"

#include <stdexcept>

namespace cider::fit {

const FamilyModel& family_model(Family f) {
  static const FamilyModel kFamilies[] = {
      {Family::Lafortune, lafortune_model::describe, lafortune_model::validate, lafortune_model::bounds,
       lafortune_model::unpack, lafortune_model::pack, lafortune_model::columns, lafortune_model::values,
       lafortune_model::set_values, lafortune_model::initial_guess},
      {Family::Microfacet, microfacet_model::describe, microfacet_model::validate, microfacet_model::bounds,
       microfacet_model::unpack, microfacet_model::pack, microfacet_model::columns, microfacet_model::values,
       microfacet_model::set_values, microfacet_model::initial_guess},
  };
  for (const FamilyModel& m : kFamilies)
    if (m.family == f) return m;
  throw std::logic_error(std::string("the fitter has no row for the family ") + to_string(f));
}

}  // namespace cider::fit
