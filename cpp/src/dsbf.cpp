#include "soundmap/dsbf.hpp"

#include <fftw3.h>

#include <cmath>
#include <stdexcept>
#include <string>

#include "soundmap/constants.hpp"

namespace soundmap {

namespace {
constexpr int kBlock = 8;  // directions per register block of the symmetric kernel
int padded(int h) { return (h + kBlock - 1) / kBlock * kBlock; }

Eigen::Vector3d horizontal_unit(double theta) { return {std::cos(theta), std::sin(theta), 0.0}; }
}  // namespace

struct Dsbf::Band {
  int first = 0, last = 0;  // bins, inclusive
  int scan = 0;             // L_b directions scanned exactly, theta_i = 2 pi i / L_b
  bool direct = false;      // scan == output grid: no interpolation
  // Centro-symmetric path: per bin a (L_b/2 x pairs) block of cos / sin of the pair phase.
  Eigen::MatrixXf cos_phase, sin_phase;
  // Generic path: per bin a (L_b x mics) block of conj steering e^{-j phi}.
  Eigen::MatrixXcf steer;
  int nbins() const { return last - first + 1; }
};

struct Dsbf::Plans {
  std::vector<fftwf_plan> r2c;  // per band (nullptr when direct)
  fftwf_plan c2r = nullptr;     // output grid
  ~Plans() {
    std::lock_guard<std::mutex> lock(fftw_planner_mutex());
    for (auto p : r2c) {
      if (p) fftwf_destroy_plan(p);
    }
    if (c2r) fftwf_destroy_plan(c2r);
  }
};

Dsbf::Dsbf(const ArrayGeometry& geometry, const DsbfParams& params)
    : params_(params), mics_(geometry.size()) {
  const DsbfParams& p = params_;
  if (p.sample_rate <= 0 || p.frame_length < 16 || p.frame_length % 2) {
    throw std::invalid_argument("Dsbf: sample_rate must be > 0 and frame_length even >= 16");
  }
  const double df = static_cast<double>(p.sample_rate) / p.frame_length;
  if (!(p.f_min > 0) || !(p.f_max > p.f_min) || p.f_max > p.sample_rate / 2.0) {
    throw std::invalid_argument("Dsbf: need 0 < f_min < f_max <= sample_rate / 2, got f_min = " +
                                std::to_string(p.f_min) + ", f_max = " + std::to_string(p.f_max));
  }
  // Stated limits (python/soundmap/limits.py): at most 3600 azimuths (steering vectors are
  // mics x bins x azimuths) and 64 sub-bands. Checked before 360 / step is converted to int.
  if (!(p.azimuth_step_deg >= 0.1 && p.azimuth_step_deg <= 90.0)) {
    throw std::invalid_argument("Dsbf: azimuth_step_deg must be in 0.1..90 (at most 3600 "
                                "azimuths, the limit), got " + std::to_string(p.azimuth_step_deg));
  }
  if (p.subbands > 64) {
    throw std::invalid_argument("Dsbf: subbands must be at most 64 (the limit), got " +
                                std::to_string(p.subbands));
  }
  const int ndir = static_cast<int>(std::lround(360.0 / p.azimuth_step_deg));
  if (ndir < 4 || std::abs(ndir * p.azimuth_step_deg - 360.0) > 1e-6) {
    throw std::invalid_argument("Dsbf: azimuth_step_deg must divide 360, got " +
                                std::to_string(p.azimuth_step_deg));
  }
  if (p.subbands < 1) throw std::invalid_argument("Dsbf: subbands must be >= 1");
  if (p.whitening < 0 || p.whitening > 1) throw std::invalid_argument("Dsbf: whitening in [0, 1]");
  azimuths_deg_ = (Eigen::VectorXd::LinSpaced(ndir, 0, ndir - 1) * p.azimuth_step_deg).cast<float>();
  rel_ = geometry.mics().colwise() - geometry.centre();
  const bool far = !(p.focus_distance > 0);

  // Antipodal pairs (horizontal positions r and -r) enable the real fast path (far field only).
  if (far && mics_ % 2 == 0 && ndir % 2 == 0) {
    std::vector<bool> used(mics_, false);
    for (int m = 0; m < mics_; ++m) {
      if (used[m]) continue;
      int mate = -1;
      for (int q = m + 1; q < mics_; ++q) {
        if (!used[q] && (rel_.col(m).head<2>() + rel_.col(q).head<2>()).norm() < 1e-6) {
          mate = q;
          break;
        }
      }
      if (mate < 0) {
        pairs_.clear();
        break;
      }
      used[m] = used[mate] = true;
      pairs_.emplace_back(m, mate);
    }
    if (static_cast<int>(pairs_.size()) * 2 != mics_) pairs_.clear();
  }

  const int k_lo = static_cast<int>(std::ceil(p.f_min / df - 1e-9));
  const int k_hi = static_cast<int>(std::floor(p.f_max / df + 1e-9));
  if (k_hi < k_lo) throw std::invalid_argument("Dsbf: the band holds no STFT bin");
  // Log-spaced sub-bands: the main-lobe width scales with 1/f, so each band spans a similar
  // relative range of widths (MLF fits one model per band).
  std::vector<int> band_of(k_hi - k_lo + 1);
  for (int k = k_lo; k <= k_hi; ++k) {
    const double r = std::log(k * df / p.f_min) / std::log(p.f_max / p.f_min);
    band_of[k - k_lo] = std::min(p.subbands - 1, std::max(0, static_cast<int>(r * p.subbands)));
  }
  const double radius = rel_.topRows<2>().colwise().norm().maxCoeff();
  for (int b = 0; b < p.subbands; ++b) {
    Band band;
    band.first = -1;
    for (int k = k_lo; k <= k_hi; ++k) {
      if (band_of[k - k_lo] == b) {
        if (band.first < 0) band.first = k;
        band.last = k;
      }
    }
    if (band.first < 0) continue;  // a band too narrow for one bin
    const double kmax = kTwoPi * band.last * df / kSpeedOfSound;
    const int order = static_cast<int>(std::ceil(kmax * radius)) + p.interpolation_margin;
    band.scan = 4 * order + 2;  // > 2 x degree of |y|^2 (2 x order), even
    if (!far || band.scan >= ndir) {
      band.scan = ndir;
      band.direct = true;
    }
    bands_.push_back(std::move(band));
  }
  band_weights_.resize(bands());
  const int total = k_hi - k_lo + 1;
  for (int b = 0; b < bands(); ++b) {
    band_weights_[b] = static_cast<float>(bands_[b].nbins()) / total;
  }

  // Steering phases phi_{k,m}(theta) = w_k tau_m(theta) (paper III-A: DSBF delays).
  for (Band& band : bands_) {
    const int L = band.scan, nb = band.nbins();
    Eigen::MatrixXd tau(L, mics_);
    for (int i = 0; i < L; ++i) {
      tau.row(i) = delays(360.0 * i / L).transpose();
    }
    if (symmetric()) {
      const int H = L / 2, P = static_cast<int>(pairs_.size());
      band.cos_phase.setZero(padded(H), P * nb);  // rows padded to whole blocks (zeros)
      band.sin_phase.setZero(padded(H), P * nb);
      for (int j = 0; j < nb; ++j) {
        const double w = kTwoPi * (band.first + j) * df;
        for (int q = 0; q < P; ++q) {
          for (int i = 0; i < H; ++i) {
            const double ph = w * tau(i, pairs_[q].first);
            band.cos_phase(i, j * P + q) = static_cast<float>(std::cos(ph));
            band.sin_phase(i, j * P + q) = static_cast<float>(std::sin(ph));
          }
        }
      }
    } else {
      band.steer.resize(L, mics_ * nb);
      for (int j = 0; j < nb; ++j) {
        const double w = kTwoPi * (band.first + j) * df;
        band.steer.middleCols(j * mics_, mics_) =
            (tau.array() * (-w)).unaryExpr([](double ph) {
              return std::complex<float>(static_cast<float>(std::cos(ph)),
                                         static_cast<float>(std::sin(ph)));
            });
      }
    }
  }

  plans_ = std::make_unique<Plans>();
  std::lock_guard<std::mutex> lock(fftw_planner_mutex());
  // Planned on scratch arrays with FFTW_UNALIGNED, executed later on per-call buffers.
  std::vector<float> re(ndir + 2);
  std::vector<fftwf_complex> co(ndir / 2 + 2);
  for (const Band& band : bands_) {
    plans_->r2c.push_back(band.direct ? nullptr
                                      : fftwf_plan_dft_r2c_1d(band.scan, re.data(), co.data(),
                                                              FFTW_ESTIMATE | FFTW_UNALIGNED));
  }
  plans_->c2r = fftwf_plan_dft_c2r_1d(ndir, co.data(), re.data(), FFTW_ESTIMATE | FFTW_UNALIGNED);
}

Dsbf::~Dsbf() = default;
Dsbf::Dsbf(Dsbf&&) noexcept = default;
Dsbf& Dsbf::operator=(Dsbf&&) noexcept = default;

std::pair<int, int> Dsbf::band_bins(int b) const {
  return {bands_.at(b).first, bands_.at(b).last};
}
int Dsbf::scan_directions(int b) const { return bands_.at(b).scan; }
int Dsbf::bands() const { return static_cast<int>(bands_.size()); }

Eigen::VectorXd Dsbf::delays(double azimuth_deg) const {
  const Eigen::Vector3d u = horizontal_unit(azimuth_deg * kPi / 180.0);
  if (params_.focus_distance > 0) {
    // Near field: spherical wavefront from a source on the focus circle (paper III-A DSBF).
    const double d = params_.focus_distance;
    const Eigen::Vector3d s = d * u;
    return ((rel_.colwise() - s).colwise().norm().array() * -1.0 + d).matrix().transpose() /
           kSpeedOfSound;
  }
  return (rel_.transpose() * u) / kSpeedOfSound;
}

Spectra Dsbf::point_source(double azimuth_deg) const {
  const Eigen::VectorXd tau = delays(azimuth_deg);
  const double df = static_cast<double>(params_.sample_rate) / params_.frame_length;
  Spectra x(mics_, bins());
  // e^{j w_k tau_m} by recursion over bins (double: no drift worth the name over 513 steps).
  Eigen::ArrayXcd cur = Eigen::ArrayXcd::Ones(mics_), step(mics_);
  for (int m = 0; m < mics_; ++m) step[m] = std::polar(1.0, kTwoPi * df * tau[m]);
  for (int k = 0; k < bins(); ++k) {
    x.col(k) = cur.cast<std::complex<float>>().matrix();
    cur *= step;
  }
  return x;
}

void Dsbf::check(const Spectra& x) const {
  if (x.rows() != mics_ || x.cols() != bins()) {
    throw std::invalid_argument("Dsbf expects spectra of " + std::to_string(mics_) + " mics x " +
                                std::to_string(bins()) + " bins, got " +
                                std::to_string(x.rows()) + " x " + std::to_string(x.cols()));
  }
}

float Dsbf::bin_weight(const Spectra& x, int k) const {
  if (params_.whitening == 0.0) return 1.0f;
  const double e = static_cast<double>(x.col(k).squaredNorm());
  if (!(e > 1e-30)) return 0.0f;  // a silent bin carries no direction
  const double w = mics_ / e;
  return static_cast<float>(params_.whitening == 1.0 ? w : std::pow(w, params_.whitening));
}

SpatialSpectrum Dsbf::spectrum(const Spectra& x) const {
  SpatialSpectrum out;
  spectrum(x, out);
  return out;
}

void Dsbf::spectrum(const Spectra& x, SpatialSpectrum& out) const {
  check(x);
  const int ndir = directions();
  if (out.azimuths_deg.size() != ndir) out.azimuths_deg = azimuths_deg_;
  out.band_power.resize(bands(), ndir);
  const float inv_m2 = 1.0f / static_cast<float>(mics_) / static_cast<float>(mics_);
  Eigen::VectorXf acc;
  std::vector<std::complex<float>> coef(ndir / 2 + 1);
  std::vector<float> grid(ndir);
  const int P = static_cast<int>(pairs_.size());
  Eigen::MatrixXf sri(P, 2), dri(P, 2);

  for (int b = 0; b < bands(); ++b) {
    const Band& band = bands_[b];
    const int L = band.scan, H = L / 2, nb = band.nbins();
    const int Hp = padded(H);
    // Symmetric path: acc = [theta_0 .. theta_{H-1}, pad, theta_H .. theta_{L-1}, pad].
    acc.setZero(symmetric() ? 2 * Hp : L);
    for (int j = 0; j < nb; ++j) {
      const int k = band.first + j;
      const float wk = bin_weight(x, k) * inv_m2 / static_cast<float>(nb);
      if (wk == 0.0f) continue;
      if (symmetric()) {
        // Pair (m, m'): y = [cos(phi) (X_m + X_m') - j sin(phi) (X_m - X_m')] / M at theta,
        // the conjugate phases at theta + 180 deg.
        for (int q = 0; q < P; ++q) {
          const std::complex<float> a = x(pairs_[q].first, k), c = x(pairs_[q].second, k);
          sri(q, 0) = a.real() + c.real();
          sri(q, 1) = a.imag() + c.imag();
          dri(q, 0) = a.real() - c.real();
          dri(q, 1) = a.imag() - c.imag();
        }
        // Register-blocked kernel: 8 directions at a time, all pairs, 4 accumulators (GCC
        // vectorizes the inner loop with plain SSE2). Eigen's GEMM costs more than the
        // arithmetic at these tiny sizes (H ~ 20-45, P = 16, 2 columns).
        const float* cp = band.cos_phase.data() + static_cast<Eigen::Index>(j) * P * Hp;
        const float* sp = band.sin_phase.data() + static_cast<Eigen::Index>(j) * P * Hp;
        float* lo = acc.data();
        using Block = Eigen::Array<float, kBlock, 1>;
        for (int i0 = 0; i0 < Hp; i0 += kBlock) {
          Block u0 = Block::Zero(), u1 = Block::Zero(), w0 = Block::Zero(), w1 = Block::Zero();
          for (int q = 0; q < P; ++q) {
            const Eigen::Map<const Block> c(cp + q * Hp + i0), sn(sp + q * Hp + i0);
            u0 += c * sri(q, 0);
            u1 += c * sri(q, 1);
            w0 += sn * dri(q, 0);
            w1 += sn * dri(q, 1);
          }
          // y(theta) = U - j W, y(theta + pi) = U + j W, with W = sin(phi) D.
          Eigen::Map<Block>(lo + i0) += wk * ((u0 + w1).square() + (u1 - w0).square());
          Eigen::Map<Block>(lo + Hp + i0) += wk * ((u0 - w1).square() + (u1 + w0).square());
        }
      } else {
        const Eigen::VectorXcf y = band.steer.middleCols(j * mics_, mics_) * x.col(k);
        acc.array() += wk * y.array().abs2();
      }
    }
    if (symmetric() && Hp != H) {
      acc.segment(H, H) = acc.segment(Hp, H).eval();
      acc.conservativeResize(L);
    }
    if (band.direct) {
      out.band_power.row(b) = acc.transpose();
      continue;
    }
    // Fourier interpolation L_b -> ndir (exact for trigonometric polynomials of degree < L_b/2).
    std::fill(coef.begin(), coef.end(), std::complex<float>(0.0f, 0.0f));
    fftwf_execute_dft_r2c(plans_->r2c[b], acc.data(), reinterpret_cast<fftwf_complex*>(coef.data()));
    coef[H] *= 0.5f;  // the Nyquist term of an even-length scan is shared by +-H
    fftwf_execute_dft_c2r(plans_->c2r, reinterpret_cast<fftwf_complex*>(coef.data()), grid.data());
    out.band_power.row(b) = Eigen::Map<const Eigen::RowVectorXf>(grid.data(), ndir) / L;
  }
  out.power.noalias() = out.band_power.transpose() * band_weights_;
}

Eigen::MatrixXd Dsbf::direct_band_power(const Spectra& x) const {
  check(x);
  const double df = static_cast<double>(params_.sample_rate) / params_.frame_length;
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(bands(), directions());
  for (int d = 0; d < directions(); ++d) {
    const Eigen::VectorXd tau = delays(azimuths_deg_[d]);
    for (int b = 0; b < bands(); ++b) {
      const Band& band = bands_[b];
      for (int k = band.first; k <= band.last; ++k) {
        std::complex<double> y(0.0, 0.0);
        for (int m = 0; m < mics_; ++m) {
          y += std::polar(1.0, -kTwoPi * k * df * tau[m]) * std::complex<double>(x(m, k));
        }
        y /= mics_;
        out(b, d) += bin_weight(x, k) * std::norm(y) / band.nbins();
      }
    }
  }
  return out;
}

Eigen::MatrixXcf Dsbf::enhance(const Spectra& x, const std::vector<double>& azimuths_deg) const {
  check(x);
  const double df = static_cast<double>(params_.sample_rate) / params_.frame_length;
  Eigen::MatrixXcf out(static_cast<Eigen::Index>(azimuths_deg.size()), bins());
  Eigen::ArrayXcf cur(mics_), step(mics_);
  for (size_t i = 0; i < azimuths_deg.size(); ++i) {
    const Eigen::VectorXd tau = delays(azimuths_deg[i]);
    for (int m = 0; m < mics_; ++m) {
      const double ph = -kTwoPi * df * tau[m];
      step[m] = {static_cast<float>(std::cos(ph)), static_cast<float>(std::sin(ph))};
    }
    cur.setOnes();
    // e^{-j w_k tau} by recursion over bins (float drift over 513 steps ~ 3e-5, harmless).
    for (int k = 0; k < bins(); ++k) {
      out(static_cast<Eigen::Index>(i), k) = (cur * x.col(k).array()).sum() / static_cast<float>(mics_);
      cur *= step;
    }
  }
  return out;
}

}  // namespace soundmap
