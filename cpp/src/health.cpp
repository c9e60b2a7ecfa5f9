#include "soundmap/health.hpp"

#include <fftw3.h>

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <complex>
#include <mutex>
#include <stdexcept>
#include <string>

#include "soundmap/array.hpp"
#include "soundmap/constants.hpp"
#include "multichannel_rfft.hpp"

namespace soundmap {

namespace {
constexpr float kEps = 1e-20f;  // health.py _EPS: a zero cross-spectrum stays zero

/// e^{j 2 pi f delay} per mic and bin (health.py _rotation): advances each mic by its delay.
/// The band's bins are consecutive, f = f0 + j df: a recursion over bins in double (an error
/// of ~1e-13 over the band, below the float32 phase it replaces), no sin / cos per bin.
Eigen::MatrixXcf rotation(const Eigen::VectorXd& delay_s, double f0, double df, Eigen::Index bins) {
  Eigen::MatrixXcf out(delay_s.size(), bins);
  for (Eigen::Index m = 0; m < delay_s.size(); ++m) {
    std::complex<double> cur = std::polar(1.0, kTwoPi * delay_s[m] * f0);
    const std::complex<double> step = std::polar(1.0, kTwoPi * delay_s[m] * df);
    for (Eigen::Index k = 0; k < bins; ++k) {
      out(m, k) = std::complex<float>(static_cast<float>(cur.real()), static_cast<float>(cur.imag()));
      const double re = cur.real() * step.real() - cur.imag() * step.imag();
      cur = {re, cur.real() * step.imag() + cur.imag() * step.real()};
    }
  }
  return out;
}

/// The inverse rfft at lags -max_lag..max_lag only, as (bins x lags) tables of the real and
/// imaginary parts' weights: (1/n) sum over the full spectrum, the band's bins counted twice
/// (their mirror images) except DC and Nyquist (real parts only).
void lag_tables(const Eigen::VectorXi& bins, int n, int max_lag, Eigen::MatrixXd& c,
                Eigen::MatrixXd& s) {
  const Eigen::Index B = bins.size(), L = 2 * max_lag + 1;
  c.resize(B, L);
  s.resize(B, L);
  for (Eigen::Index j = 0; j < B; ++j) {
    const int k = bins[j];
    const bool edge = k == 0 || 2 * k == n;
    for (Eigen::Index l = 0; l < L; ++l) {
      const double ph = kTwoPi * k * static_cast<double>(l - max_lag) / n;
      c(j, l) = (edge ? 1.0 : 2.0) * std::cos(ph) / n;
      s(j, l) = edge ? 0.0 : 2.0 * std::sin(ph) / n;
    }
  }
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const size_t h = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<long>(h), v.end());
  if (v.size() % 2) return v[h];
  const double hi = v[h];
  return 0.5 * (*std::max_element(v.begin(), v.begin() + static_cast<long>(h)) + hi);
}
}  // namespace

Eigen::VectorXd channel_power(const ChannelRows& hop) {
  Eigen::VectorXd out(hop.rows());
  const Eigen::Index n = hop.cols();
  for (Eigen::Index m = 0; m < hop.rows(); ++m) {
    const float* x = hop.row(m).data();
    // Four partial sums: the loop vectorizes without -ffast-math (fixed order, deterministic).
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    Eigen::Index i = 0;
    for (; i + 4 <= n; i += 4) {
      s0 += static_cast<double>(x[i]) * x[i];
      s1 += static_cast<double>(x[i + 1]) * x[i + 1];
      s2 += static_cast<double>(x[i + 2]) * x[i + 2];
      s3 += static_cast<double>(x[i + 3]) * x[i + 3];
    }
    for (; i < n; ++i) s0 += static_cast<double>(x[i]) * x[i];
    out[m] = n > 0 ? ((s0 + s1) + (s2 + s3)) / static_cast<double>(n) : 0.0;
  }
  return out;
}

struct DelayCross::Plan : MultiChannelRfft {
  using MultiChannelRfft::MultiChannelRfft;
};

DelayCross::DelayCross(const Eigen::MatrixX3d& mics, int frame_length, double sample_rate,
                       double f_min, double f_max)
    : mics_(mics), n_(frame_length), fs_(sample_rate) {
  if (mics.rows() < 1 || frame_length < 4 || !(sample_rate > 0)) {
    throw std::invalid_argument("DelayCross: needs mics, a frame of >= 4 samples, a rate > 0");
  }
  // numpy's rfftfreq and the band mask of health.py, to the same bins.
  const double step = 1.0 / (n_ * (1.0 / fs_));
  std::vector<int> k;
  for (int i = 0; i <= n_ / 2; ++i) {
    const double f = i * step;
    if (f >= f_min && f <= f_max) k.push_back(i);
  }
  bins_ = Eigen::Map<const Eigen::VectorXi>(k.data(), static_cast<Eigen::Index>(k.size()));
  freq_ = bins_.cast<double>() * step;
  window_.resize(n_);  // numpy's hanning: symmetric
  for (int i = 0; i < n_; ++i) {
    window_[i] = static_cast<float>(0.5 + 0.5 * std::cos(kPi * (1 - n_ + 2 * i) / (n_ - 1)));
  }
  lag_tables(bins_, n_, kMaxLag, lag_cos_, lag_sin_);
  plan_ = std::make_unique<Plan>(n_, static_cast<int>(mics.rows()));
}

DelayCross::~DelayCross() = default;
DelayCross::DelayCross(DelayCross&&) noexcept = default;
DelayCross& DelayCross::operator=(DelayCross&&) noexcept = default;

std::optional<Eigen::MatrixXcf> DelayCross::residual(const ChannelRows& frame, double azimuth_deg,
                                                     const std::vector<bool>& use) const {
  const Eigen::Index M = mics_.rows(), B = bins_.size();
  if (frame.rows() != M || frame.cols() != n_ || static_cast<Eigen::Index>(use.size()) != M) {
    throw std::invalid_argument("DelayCross: expects " + std::to_string(M) + " x " +
                                std::to_string(n_) + " samples and " + std::to_string(M) +
                                " use flags");
  }
  Eigen::MatrixXcf spec(M, B);
  {
    std::lock_guard<std::mutex> lock(plan_->exec);
    Eigen::Map<Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>> in(
        plan_->in, M, n_);
    in = (frame.array().rowwise() * window_.array().transpose()).matrix();
    fftwf_execute(plan_->fwd);
    const auto* out = reinterpret_cast<const std::complex<float>*>(plan_->out);
    const Eigen::Index nb = n_ / 2 + 1;
    for (Eigen::Index m = 0; m < M; ++m)
      for (Eigen::Index j = 0; j < B; ++j) spec(m, j) = out[m * nb + bins_[j]];
  }
  const double az = azimuth_deg * (kPi / 180.0);
  const double ux = std::cos(az), uy = std::sin(az);
  // Arrival (s) of a far-field wave from az: earlier for mics facing the source.
  const Eigen::VectorXd arrival = -(mics_.col(0) * ux + mics_.col(1) * uy) / kSpeedOfSound;
  const double f0 = freq_.size() ? freq_[0] : 0.0, df = fs_ / n_;
  Eigen::MatrixXcf x = spec.cwiseProduct(rotation(arrival, f0, df, B));
  // PHAT cross-spectrum with the beam of the other mics in use (health.py
  // _leave_one_out_cross): a mic inside its own reference would pull its phase toward 0.
  Eigen::RowVectorXcf beam = Eigen::RowVectorXcf::Zero(B);
  for (Eigen::Index m = 0; m < M; ++m)
    if (use[static_cast<size_t>(m)]) beam += x.row(m);
  for (Eigen::Index m = 0; m < M; ++m) {
    const bool in_beam = use[static_cast<size_t>(m)];
    for (Eigen::Index j = 0; j < B; ++j) {
      // x conj(beam) / (|x conj(beam)| + eps), spelled out (std::complex would call hypot)
      const std::complex<float> a = x(m, j), b = in_beam ? beam[j] - a : beam[j];
      const float re = a.real() * b.real() + a.imag() * b.imag();
      const float im = a.imag() * b.real() - a.real() * b.imag();
      const float mag = std::sqrt(re * re + im * im) + kEps;
      x(m, j) = {re / mag, im / mag};
    }
  }
  const std::optional<Eigen::VectorXd> bend = smooth_delays(gcc_peaks(x), ux, uy, use);
  if (!bend) return std::nullopt;
  // The bend is taken out of each mic's residual.
  x.array() *= rotation(*bend / fs_, f0, df, B).array();
  return x;
}

Eigen::VectorXd DelayCross::gcc_peaks(const Eigen::MatrixXcf& cross, int max_lag) const {
  const Eigen::Index M = cross.rows(), B = bins_.size(), L = 2 * max_lag + 1;
  if (cross.cols() != B) throw std::invalid_argument("gcc_peaks: cross-spectra on bins()");
  if (max_lag < 1) throw std::invalid_argument("gcc_peaks: max_lag >= 1");
  Eigen::MatrixXd c_other, s_other;  // another reach than the constructor's tables
  if (max_lag != kMaxLag) lag_tables(bins_, n_, max_lag, c_other, s_other);
  const Eigen::MatrixXd& c = max_lag == kMaxLag ? lag_cos_ : c_other;
  const Eigen::MatrixXd& s = max_lag == kMaxLag ? lag_sin_ : s_other;
  const Eigen::MatrixXd g = cross.real().cast<double>() * c - cross.imag().cast<double>() * s;
  Eigen::VectorXd tau(M);
  for (Eigen::Index m = 0; m < M; ++m) {
    Eigen::Index lag = 0;
    for (Eigen::Index l = 1; l < L; ++l)
      if (g(m, l) > g(m, lag)) lag = l;  // the first maximum, as argmax
    double frac = 0.0;
    if (lag > 0 && lag < L - 1) {
      const double y0 = g(m, lag - 1), y1 = g(m, lag), y2 = g(m, lag + 1);
      frac = std::clamp(0.5 * (y0 - y2) / (y0 - 2.0 * y1 + y2 - kEps), -0.5, 0.5);
    }
    tau[m] = static_cast<double>(lag - max_lag) + frac;
  }
  return tau;
}

std::optional<Eigen::VectorXd> DelayCross::smooth_delays(const Eigen::VectorXd& tau, double ux,
                                                         double uy,
                                                         const std::vector<bool>& use) const {
  const Eigen::Index M = mics_.rows();
  int in_use = 0;
  std::vector<double> used;
  for (Eigen::Index m = 0; m < M; ++m)
    if (use[static_cast<size_t>(m)]) {
      ++in_use;
      used.push_back(tau[m]);
    }
  if (in_use < 10) return Eigen::VectorXd::Zero(M);  // too few to tell a bend from a delay
  Eigen::MatrixXd basis(M, 5);
  for (Eigen::Index m = 0; m < M; ++m) {
    const double a = mics_(m, 0) * ux + mics_(m, 1) * uy;   // along u
    const double b = -mics_(m, 0) * uy + mics_(m, 1) * ux;  // across u
    basis.row(m) << 1.0, a, b, a * a, b * b;
  }
  Eigen::VectorXd r = tau.array() - median(used);
  Eigen::VectorXd coef = Eigen::VectorXd::Zero(5);
  for (int it = 0; it < 3; ++it) {
    Eigen::VectorXd w(M);
    for (Eigen::Index m = 0; m < M; ++m) {
      const double q = r[m] / 0.3;  // Cauchy weight, scale 0.3 samples
      w[m] = use[static_cast<size_t>(m)] ? 1.0 / (1.0 + q * q) : 0.0;
    }
    const Eigen::MatrixXd bw = basis.transpose() * w.asDiagonal();
    const Eigen::MatrixXd a = bw * basis + 1e-12 * Eigen::MatrixXd::Identity(5, 5);
    coef = a.partialPivLu().solve(bw * tau);
    r = tau - basis * coef;
  }
  int close = 0;
  for (Eigen::Index m = 0; m < M; ++m)
    if (use[static_cast<size_t>(m)] && std::abs(r[m]) < 0.5) ++close;
  if (!coef.allFinite() || close < 0.5 * in_use) return std::nullopt;  // no one wavefront
  return basis.rightCols(4) * coef.tail(4);
}

}  // namespace soundmap
