// The fitter's reflectance families, one row per cider::Family (family_model.h).
#include "family_model.h"

#include <stdexcept>

namespace cider::fit {

const FamilyModel& family_model(Family f) {
  static const FamilyModel* const kFamilies[] = {&lafortune_family(), &microfacet_family()};
  for (const FamilyModel* m : kFamilies)
    if (m->family == f) return *m;
  throw std::logic_error(std::string("the fitter has no row for the family ") + to_string(f));
}

}  // namespace cider::fit
