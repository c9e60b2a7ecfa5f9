#include "soundmap/fbs.hpp"

namespace soundmap {

Separation FrequencyBandSelector::select(Eigen::MatrixXcf enhanced) {
  Separation s;
  const Eigen::Index n = enhanced.rows(), bins = enhanced.cols();
  s.owner = Eigen::VectorXi::Constant(bins, -1);
  s.separated = Eigen::MatrixXcf::Zero(n, bins);
  if (n > 0) {
    for (Eigen::Index k = 0; k < bins; ++k) {
      Eigen::Index arg;
      if (enhanced.col(k).cwiseAbs2().maxCoeff(&arg) <= 0.0f) continue;
      s.owner[k] = static_cast<int>(arg);
      s.separated(arg, k) = enhanced(arg, k);
    }
  }
  s.enhanced = std::move(enhanced);
  return s;
}

Separation FrequencyBandSelector::separate(const Spectra& x,
                                           const std::vector<Detection>& detections) const {
  std::vector<double> az;
  az.reserve(detections.size());
  for (const Detection& d : detections) az.push_back(d.azimuth_deg);
  return select(dsbf_->enhance(x, az));
}

}  // namespace soundmap
