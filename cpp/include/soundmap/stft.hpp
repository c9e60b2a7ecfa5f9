// Short-time Fourier transform of multichannel frames (paper V-B: 1024 points, shift 512, 16 kHz).
#pragma once

#include <Eigen/Core>
#include <complex>
#include <memory>
#include <mutex>

#include "soundmap/params.hpp"

namespace soundmap {

/// FFTW's planner is not thread-safe (execution of a finished plan is): every stage that makes
/// FFTW plans takes this one lock.
std::mutex& fftw_planner_mutex();

/// Complex spectra of one frame: one row per channel, one column per bin (0 .. frame/2).
using Spectra = Eigen::Matrix<std::complex<float>, Eigen::Dynamic, Eigen::Dynamic>;
/// Audio samples, one channel per row (numpy's layout: a hop or a frame of mics x samples).
using RowMatrixXf = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// The frames every stage shares (config section [frontend]).
#define SOUNDMAP_STFT_PARAMS(X)                                                                  \
  X(int, sample_rate, 16000, "", "Hz", 1.0, kInf, "the whole pipeline runs at this rate (paper V-B)") \
  X(int, frame_length, 1024, "", "samples", 16.0, kInf, "64 ms")                               \
  X(int, hop_length, 512, "", "samples", 1.0, kInf, "32 ms")

struct StftParams {
  SOUNDMAP_PARAMS(StftParams, SOUNDMAP_STFT_PARAMS)
};

/// Hann-windowed real FFT of a (channels × frame_length) block, FFTW3 underneath.
/// Plans are made once per (channels, frame_length); `forward` is then allocation-free.
class Stft {
 public:
  Stft(int channels, const StftParams& params = {});
  ~Stft();
  Stft(Stft&&) noexcept;
  Stft& operator=(Stft&&) noexcept;
  Stft(const Stft&) = delete;
  Stft& operator=(const Stft&) = delete;

  int channels() const { return channels_; }
  int bins() const { return params_.frame_length / 2 + 1; }
  const StftParams& params() const { return params_; }
  /// Frequency of bin k in Hz.
  double bin_frequency(int k) const {
    return static_cast<double>(k) * params_.sample_rate / params_.frame_length;
  }
  const Eigen::VectorXf& window() const { return window_; }

  /// frame: channels × frame_length samples (row-major view is fine). Output: channels × bins.
  void forward(const Eigen::Ref<const Eigen::MatrixXf>& frame, Spectra& out) const;
  Spectra forward(const Eigen::Ref<const Eigen::MatrixXf>& frame) const;
  /// The same from channel-contiguous samples (the chain's frame buffer, a C-order numpy
  /// array): each channel is windowed straight into FFTW's input, no transposed copy.
  void forward_rows(const Eigen::Ref<const RowMatrixXf>& frame, Spectra& out) const;

  /// Inverse of one channel's spectrum (bins) to a windowed time frame (frame_length), for
  /// overlap-add synthesis of separated signals (Hann at 50 % overlap sums to one).
  Eigen::VectorXf inverse(const Eigen::Ref<const Eigen::VectorXcf>& spectrum) const;

 private:
  /// The planned transform of the windowed input (plans_->in; exec held): out = channels x bins.
  void execute(Spectra& out) const;
  /// Throws std::invalid_argument unless the frame is channels x frame_length.
  void check_frame(Eigen::Index rows, Eigen::Index cols) const;
  struct Plans;
  int channels_;
  StftParams params_;
  Eigen::VectorXf window_;
  std::unique_ptr<Plans> plans_;
};

}  // namespace soundmap
