#pragma once
// A synthetic samples file (rig-like directions, known parameters written into the header
// as "truth"), so that fitting methods can be validated without rendering.
#include <string>

#include "cider/fit/samples_file.h"
#include "cider/fit/synthetic.h"

namespace cider::fit {

SamplesFile synthetic_samples_file(int nx, int ny, int lobes, double noise_sigma, uint64_t seed);
// The truth stored by synthetic_samples_file (empty if the file has none).
std::vector<Params> truth_from_header(const SamplesFile& f);

}  // namespace cider::fit
