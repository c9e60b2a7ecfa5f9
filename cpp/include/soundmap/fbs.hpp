// Frequency Band Selection (FBS, paper III-A and its ref. [9]): separate the localized sources
// by giving every frequency bin to the source whose DSBF-enhanced component is strongest.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "soundmap/dsbf.hpp"
#include "soundmap/mlf.hpp"

namespace soundmap {

struct Separation {
  Eigen::MatrixXcf enhanced;   ///< n_det x bins: DSBF output toward each detection
  Eigen::MatrixXcf separated;  ///< n_det x bins: enhanced, zero where another source is larger
  Eigen::VectorXi owner;       ///< bins: index of the detection that owns the bin (-1: none)
};

/// FBS assumes the sources' frequency components do not overlap (W-disjoint), so per bin the
/// largest enhanced component is the source that produced it; the others are zeroed.
class FrequencyBandSelector {
 public:
  explicit FrequencyBandSelector(const Dsbf& dsbf) : dsbf_(&dsbf) {}

  Separation separate(const Spectra& x, const std::vector<Detection>& detections) const;
  /// The selection alone, on given enhanced spectra (n_det x bins).
  static Separation select(Eigen::MatrixXcf enhanced);

 private:
  const Dsbf* dsbf_;  ///< not owned: the FrontEnd owns both
};

}  // namespace soundmap
