#include "soundmap/stft.hpp"

#include <fftw3.h>

#include <cmath>
#include <mutex>
#include <stdexcept>
#include <string>

#include "soundmap/constants.hpp"

#include "multichannel_rfft.hpp"

namespace soundmap {

std::mutex& fftw_planner_mutex() {
  static std::mutex m;
  return m;
}

// The forward transform's scratch and plan (MultiChannelRfft) plus the one-channel inverse.
struct Stft::Plans : MultiChannelRfft {
  float* inv_out = nullptr;         // n
  fftwf_complex* inv_in = nullptr;  // n/2+1
  fftwf_plan inv = nullptr;

  Plans(int n_, int ch) : MultiChannelRfft(n_, ch) {
    std::lock_guard<std::mutex> lock(fftw_planner_mutex());
    inv_out = fftwf_alloc_real(n);
    inv_in = fftwf_alloc_complex(n / 2 + 1);
    if (!inv_out || !inv_in) throw std::bad_alloc();
    inv = fftwf_plan_dft_c2r_1d(n, inv_in, inv_out, FFTW_ESTIMATE);
    if (!inv) throw std::runtime_error("FFTW could not plan a size-" + std::to_string(n) +
                                       " transform");
  }
  ~Plans() {
    std::lock_guard<std::mutex> lock(fftw_planner_mutex());
    if (inv) fftwf_destroy_plan(inv);
    fftwf_free(inv_out);
    fftwf_free(inv_in);
  }
};

Stft::Stft(int channels, const StftParams& params) : channels_(channels), params_(params) {
  if (channels < 1) throw std::invalid_argument("Stft needs at least one channel");
  if (params.frame_length < 16 || params.frame_length % 2 != 0) {
    throw std::invalid_argument("frame_length must be even and >= 16, got " +
                                std::to_string(params.frame_length));
  }
  if (params.hop_length < 1 || params.hop_length > params.frame_length) {
    throw std::invalid_argument("hop_length must be in 1..frame_length");
  }
  if (params.sample_rate <= 0) throw std::invalid_argument("sample_rate must be positive");
  const int n = params.frame_length;
  // Periodic Hann: at hop n/2 the windows sum to exactly one (overlap-add synthesis).
  window_ = (0.5 - 0.5 * (Eigen::ArrayXd::LinSpaced(n, 0, n - 1) * (kTwoPi / n)).cos())
                .cast<float>()
                .matrix();
  plans_ = std::make_unique<Plans>(n, channels);
}

Stft::~Stft() = default;
Stft::Stft(Stft&&) noexcept = default;
Stft& Stft::operator=(Stft&&) noexcept = default;

void Stft::check_frame(Eigen::Index rows, Eigen::Index cols) const {
  if (rows != channels_ || cols != params_.frame_length) {
    throw std::invalid_argument("Stft::forward expects " + std::to_string(channels_) + " x " +
                                std::to_string(params_.frame_length) + " samples, got " +
                                std::to_string(rows) + " x " + std::to_string(cols));
  }
}

void Stft::forward(const Eigen::Ref<const Eigen::MatrixXf>& frame, Spectra& out) const {
  const int n = params_.frame_length;
  check_frame(frame.rows(), frame.cols());
  std::lock_guard<std::mutex> lock(plans_->exec);
  Eigen::Map<Eigen::MatrixXf> in(plans_->in, n, channels_);
  in = (frame.transpose().array().colwise() * window_.array()).matrix();
  execute(out);
}

void Stft::forward_rows(const Eigen::Ref<const RowMatrixXf>& frame, Spectra& out) const {
  const int n = params_.frame_length;
  check_frame(frame.rows(), frame.cols());
  std::lock_guard<std::mutex> lock(plans_->exec);
  // FFTW's input is channel-contiguous, as the rows are: the same products as forward().
  Eigen::Map<RowMatrixXf> in(plans_->in, channels_, n);
  in = (frame.array().rowwise() * window_.array().transpose()).matrix();
  execute(out);
}

void Stft::execute(Spectra& out) const {
  fftwf_execute(plans_->fwd);
  const Eigen::Map<const Eigen::Matrix<std::complex<float>, Eigen::Dynamic, Eigen::Dynamic>> res(
      reinterpret_cast<const std::complex<float>*>(plans_->out), bins(), channels_);
  out = res.transpose();
}

Spectra Stft::forward(const Eigen::Ref<const Eigen::MatrixXf>& frame) const {
  Spectra out;
  forward(frame, out);
  return out;
}

Eigen::VectorXf Stft::inverse(const Eigen::Ref<const Eigen::VectorXcf>& spectrum) const {
  const int n = params_.frame_length;
  if (spectrum.size() != bins()) {
    throw std::invalid_argument("Stft::inverse expects " + std::to_string(bins()) + " bins");
  }
  std::lock_guard<std::mutex> lock(plans_->exec);
  Eigen::Map<Eigen::VectorXcf>(reinterpret_cast<std::complex<float>*>(plans_->inv_in), bins()) =
      spectrum;
  fftwf_execute(plans_->inv);
  // FFTW's c2r is unnormalised. The analysis window is not re-applied: Hann analysis at 50 %
  // overlap already sums to one, so plain overlap-add of these frames restores the signal.
  return Eigen::Map<const Eigen::VectorXf>(plans_->inv_out, n) / static_cast<float>(n);
}

}  // namespace soundmap
