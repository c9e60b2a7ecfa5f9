#include "soundmap/background.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace soundmap {

BackgroundSpectrum::BackgroundSpectrum(const BackgroundParams& params) : params_(params) {
  if (!(params.background_quantile >= 0.0 && params.background_quantile <= 1.0)) {
    throw std::invalid_argument("background_quantile must be in [0, 1]");
  }
  if (!(params.background_time_constant >= 0.0)) {
    throw std::invalid_argument("background_time_constant must be >= 0 s");
  }
  keep_ = params.background_time_constant > 0.0 && params.frame_period > 0.0
              ? static_cast<float>(std::exp(-params.frame_period / params.background_time_constant))
              : 0.0f;
}

Eigen::VectorXf BackgroundSpectrum::frame_level(const SpatialSpectrum& spectrum, double quantile) {
  const Eigen::Index B = spectrum.band_power.rows(), D = spectrum.band_power.cols();
  Eigen::VectorXf out = Eigen::VectorXf::Zero(B);
  if (D == 0) return out;
  std::vector<float> row(static_cast<size_t>(D));
  const auto k = static_cast<std::ptrdiff_t>(
      std::clamp<double>(std::floor(quantile * static_cast<double>(D - 1) + 0.5), 0.0,
                         static_cast<double>(D - 1)));
  for (Eigen::Index b = 0; b < B; ++b) {
    for (Eigen::Index d = 0; d < D; ++d) row[static_cast<size_t>(d)] = spectrum.band_power(b, d);
    std::nth_element(row.begin(), row.begin() + k, row.end());
    out[b] = row[static_cast<size_t>(k)];
  }
  return out;
}

const Eigen::VectorXf& BackgroundSpectrum::update(const SpatialSpectrum& spectrum) {
  const Eigen::VectorXf now = frame_level(spectrum, params_.background_quantile);
  if (level_.size() != now.size()) {
    level_ = now;  // first frame (or the bands changed): nothing to smooth with
    return level_;
  }
  // Smoothing lowers the variance of the estimate while the background is steady; a rise is
  // taken at once, since a louder frame carries its own reverberation (no lag, no false lobes
  // of the onset's reflections over a stale low level).
  for (Eigen::Index b = 0; b < now.size(); ++b) {
    const float smooth = keep_ * level_[b] + (1.0f - keep_) * now[b];
    level_[b] = std::max(now[b], smooth);
  }
  return level_;
}

}  // namespace soundmap
