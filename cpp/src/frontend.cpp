#include "soundmap/frontend.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "soundmap/constants.hpp"

namespace soundmap {

namespace {
DsbfParams with_stft(DsbfParams d, const StftParams& s) {
  d.sample_rate = s.sample_rate;
  d.frame_length = s.frame_length;
  return d;
}
BackgroundParams with_stft(BackgroundParams b, const StftParams& s) {
  b.frame_period = static_cast<double>(s.hop_length) / s.sample_rate;
  return b;
}
}  // namespace

FrontEnd::FrontEnd(const ArrayGeometry& geometry, const FrontEndParams& params)
    : params_(params),
      stft_(geometry.size(), params.stft),
      dsbf_(geometry, with_stft(params.dsbf, params.stft)),
      mlf_(dsbf_, params.mlf),
      background_(with_stft(params.background, params.stft)),
      method_(&spatial_spectrum_method(params.spatial_spectrum)) {
  params_.dsbf = dsbf_.params();
  params_.background = background_.params();
  if (params_.spectrum_frames < 1) {
    throw std::invalid_argument("frontend.spectrum_frames must be >= 1 (1 = each frame alone)");
  }
}

FrameResult FrontEnd::process_spectra(const Spectra& x, double t) {
  FrameResult r;
  r.t = t;
  method_->compute(dsbf_, x, r.spectrum);
  if (params_.spectrum_frames > 1) average_with_history(r.spectrum);
  r.background = background_.update(r.spectrum);
  r.detections = mlf_.fit(r.spectrum, r.background);
  std::vector<double> az;
  for (const Detection& d : r.detections) az.push_back(d.azimuth_deg);
  Eigen::MatrixXcf enhanced = dsbf_.enhance(x, az);
  // Detection power: DSBF output power toward the source, per-bin mean over the DSBF band
  // (same scale as |Stft|^2 of a mono signal at the array centre).
  for (size_t i = 0; i < r.detections.size(); ++i) {
    double p = 0.0;
    int n = 0;
    for (int b = 0; b < dsbf_.bands(); ++b) {
      const auto [k0, k1] = dsbf_.band_bins(b);
      p += enhanced.row(static_cast<Eigen::Index>(i)).segment(k0, k1 - k0 + 1).squaredNorm();
      n += k1 - k0 + 1;
    }
    r.detections[i].power = p / std::max(n, 1);
  }
  // Strongest first by that power (MLF's own order follows the whitened peak heights).
  std::vector<size_t> order(r.detections.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return r.detections[a].power > r.detections[b].power;
  });
  std::vector<Detection> sorted;
  Eigen::MatrixXcf enhanced_sorted(enhanced.rows(), enhanced.cols());
  for (size_t i = 0; i < order.size(); ++i) {
    sorted.push_back(r.detections[order[i]]);
    enhanced_sorted.row(static_cast<Eigen::Index>(i)) =
        enhanced.row(static_cast<Eigen::Index>(order[i]));
  }
  r.detections = std::move(sorted);
  Separation sep = FrequencyBandSelector::select(std::move(enhanced_sorted));
  r.separated = std::move(sep.separated);
  return r;
}

void FrontEnd::average_with_history(SpatialSpectrum& s) {
  const size_t keep = static_cast<size_t>(params_.spectrum_frames - 1);
  BandPower sum = s.band_power;
  for (const BandPower& h : history_) sum += h;
  const float count = static_cast<float>(history_.size() + 1);
  if (history_.size() < keep) {
    history_.push_back(s.band_power);
  } else {
    history_[next_] = s.band_power;
    next_ = (next_ + 1) % keep;
  }
  s.band_power = sum / count;
  s.power.noalias() = s.band_power.transpose() * dsbf_.band_weights();
}

void FrontEnd::turned(double radians) {
  if (history_.empty() || radians == 0.0) return;
  // A world direction at array azimuth a before the turn is at a - turn after it:
  // new[i] = old[i + shift] on the circular grid, linearly interpolated.
  const int D = dsbf_.directions();
  const double step = 360.0 / D;
  const double shift = std::remainder(radians * 180.0 / kPi, 360.0) / step;
  const double whole = std::floor(shift);
  const float frac = static_cast<float>(shift - whole);
  const int k = static_cast<int>(whole);
  BandPower rotated;
  for (BandPower& h : history_) {
    rotated.resize(h.rows(), h.cols());
    for (int i = 0; i < D; ++i) {
      const int a = ((i + k) % D + D) % D, b = (a + 1) % D;
      rotated.col(i) = (1.0f - frac) * h.col(a) + frac * h.col(b);
    }
    h.swap(rotated);
  }
}

FrameResult FrontEnd::process(const Eigen::Ref<const Eigen::MatrixXf>& frame, double t) {
  return process_spectra(stft_.forward(frame), t);
}

FrameResult FrontEnd::process_rows(const Eigen::Ref<const RowMatrixXf>& frame, double t) {
  Spectra x;
  stft_.forward_rows(frame, x);
  return process_spectra(x, t);
}

std::vector<FrameResult> FrontEnd::process_recording(
    const Eigen::Ref<const Eigen::MatrixXf>& samples) {
  const int n = params_.stft.frame_length, hop = params_.stft.hop_length;
  if (samples.rows() != stft_.channels()) {
    throw std::invalid_argument("recording has " + std::to_string(samples.rows()) +
                                " channels but the array has " +
                                std::to_string(stft_.channels()) + " mics");
  }
  if (samples.cols() < n) {
    throw std::invalid_argument("recording has " + std::to_string(samples.cols()) +
                                " samples, shorter than one frame (" + std::to_string(n) + ")");
  }
  if (!samples.allFinite()) throw std::invalid_argument("recording contains NaN or Inf samples");
  const Eigen::Index frames = (samples.cols() - n) / hop + 1;
  reset();  // a recording is a stream of its own
  std::vector<FrameResult> out;
  out.reserve(static_cast<size_t>(frames));
  Spectra x;
  for (Eigen::Index i = 0; i < frames; ++i) {
    stft_.forward(samples.middleCols(i * hop, n), x);
    out.push_back(process_spectra(
        x, static_cast<double>(i * hop + n / 2) / params_.stft.sample_rate));
  }
  return out;
}

}  // namespace soundmap
