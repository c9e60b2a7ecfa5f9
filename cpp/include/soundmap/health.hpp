// Channel health's per-frame arithmetic (python/soundmap/health.py, issue #12): what the
// monitor needs from the frames, done where the samples are. The decisions (gates, states,
// averaging windows, events) stay in Python; this is plain data in and out.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <optional>
#include <vector>

namespace soundmap {

/// A hop or a frame, one channel per row; rows may be strided (a view of the newest hop).
using ChannelRows = Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>,
                               0, Eigen::OuterStride<>>;

/// Mean square of each channel (row) of a hop, summed in double: the channel levels the
/// monitor averages over its window.
Eigen::VectorXd channel_power(const ChannelRows& hop);

/// The delay check's per-frame residual (health.py, ChannelHealth._add_cross): each mic's PHAT
/// cross-spectrum with the beam of the *other* mics in use, steered at the frame's dominant
/// azimuth (far-field delays taken out), less the frame's smooth delay surface over the array.
class DelayCross {
 public:
  /// mics: M x 3 positions (m, as the geometry file); the band is [f_min, f_max] Hz of an
  /// n-point rfft (a symmetric Hann window, as numpy's hanning).
  DelayCross(const Eigen::MatrixX3d& mics, int frame_length, double sample_rate, double f_min,
             double f_max);
  ~DelayCross();
  DelayCross(DelayCross&&) noexcept;
  DelayCross& operator=(DelayCross&&) noexcept;

  /// The rfft bins of the band.
  const Eigen::VectorXi& bins() const { return bins_; }
  /// frame: M x frame_length; use: the mics in the beam (at least 3). Returns M x bins, or
  /// nothing when fewer than half the mics in use fit one smooth wavefront (several sources,
  /// reverb: no reference this frame).
  std::optional<Eigen::MatrixXcf> residual(const ChannelRows& frame, double azimuth_deg,
                                           const std::vector<bool>& use) const;
  /// One frame's per-mic GCC-PHAT peak lag (samples) of cross-spectra on bins(), within
  /// +-max_lag, refined by the parabola through the peak and its neighbours.
  Eigen::VectorXd gcc_peaks(const Eigen::MatrixXcf& cross, int max_lag = kMaxLag) const;
  /// What a bend and a delayed mic can add to far-field steering (samples); a farther peak
  /// in one frame is noise.
  static constexpr int kMaxLag = 4;
  /// The part of per-mic delays tau (samples) that is smooth over the array (a plane and the
  /// curvature along and across the direction u), without its constant: Cauchy-reweighted
  /// least squares over the mics in use. Nothing when fewer than half of them lie within 0.5
  /// samples of the fit.
  std::optional<Eigen::VectorXd> smooth_delays(const Eigen::VectorXd& tau, double ux, double uy,
                                               const std::vector<bool>& use) const;

 private:
  struct Plan;
  Eigen::MatrixX3d mics_;
  int n_ = 0;
  double fs_ = 0.0;
  Eigen::VectorXi bins_;
  Eigen::VectorXd freq_;  ///< Hz of bins_
  Eigen::VectorXf window_;
  Eigen::MatrixXd lag_cos_, lag_sin_;  ///< gcc_peaks' tables at kMaxLag (bins x lags)
  std::unique_ptr<Plan> plan_;
};

}  // namespace soundmap
