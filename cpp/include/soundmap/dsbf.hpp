// Delay-and-sum beamforming (DSBF, paper III-A): the spatial spectrum over azimuth, per sub-band,
// and the DSBF-enhanced spectrum toward one direction (the input of FBS, paper [9]).
#pragma once

#include <Eigen/Core>
#include <complex>
#include <memory>
#include <utility>
#include <vector>

#include "soundmap/array.hpp"
#include "soundmap/stft.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// DSBF spatial spectrum (paper III-A, V-B); config section [frontend].
#define SOUNDMAP_DSBF_PARAMS(X)                                                                  \
  X(int, sample_rate, 16000, "-", "Hz", 1.0, kInf, "the front-end sets it from its StftParams") \
  X(int, frame_length, 1024, "-", "samples", 16.0, kInf,                                       \
    "bins = frame_length / 2 + 1; the front-end sets it from its StftParams")                  \
  X(double, f_min, 700.0, "", "Hz", 0.0, kInf, "DSBF band (paper V-B)")                        \
  X(double, f_max, 3000.0, "", "Hz", 0.0, kInf, "upper end of the DSBF band")                  \
  X(double, azimuth_step_deg, 1.0, "", "deg", 0.1, 90.0,                                       \
    "spatial-spectrum grid 0, step, .. < 360 (must divide 360)")                               \
  X(int, subbands, 6, "", "", 1.0, 64.0,                                                       \
    "log-spaced DSBF sub-bands of [f_min, f_max]; MLF fits its main-lobe model per band")      \
  X(double, focus_distance, 0.0, "", "m", -kInf, kInf,                                         \
    "far field when <= 0 (config: null), else focus on a circle of this radius")               \
  X(double, whitening, 1.0, "", "", 0.0, 1.0,                                                  \
    "per-bin weight (M / sum_m |X_m|^2)^w: 1 = every bin counts once (PHAT-like, so the "      \
    "narrow high-frequency lobes are not drowned by speech's strong low harmonics), 0 = plain " \
    "DSBF power")                                                                              \
  X(int, interpolation_margin, 3, "-", "", 0.0, kInf,                                          \
    "extra Fourier orders beyond k R kept by the coarse scan; 3 gives < 1e-5 relative error "  \
    "against the direct computation on soundmap32 (tests/cpp/test_dsbf.cpp)")

struct DsbfParams {
  SOUNDMAP_PARAMS(DsbfParams, SOUNDMAP_DSBF_PARAMS)
};

/// Power over an azimuth grid (paper Fig. 1, "spatial spectrum"), per sub-band and in total.
/// Scale: per-bin average of |y|^2 with y the DSBF output (same scale as the Stft of a mono
/// signal at the array centre) times the bin weight; whitened, a lone source peaks at 1.
using BandPower = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
#define SOUNDMAP_SPATIAL_SPECTRUM_FIELDS(X)                                                    \
  X(Eigen::VectorXf, azimuths_deg, {}, "n_dirs, robot frame, counter-clockwise from x")        \
  X(BandPower, band_power, {}, "bands x n_dirs")                                               \
  X(Eigen::VectorXf, power, {}, "n_dirs: bin-weighted mean of the bands")

struct SpatialSpectrum {
  SOUNDMAP_FIELDS(SpatialSpectrum, SOUNDMAP_SPATIAL_SPECTRUM_FIELDS)
};

/// DSBF of one geometry. Steering vectors are precomputed at construction.
///
/// Speed (why the coarse scan): in the far field the beam output of bin k, y_k(theta), is a
/// trigonometric polynomial in theta of degree ~ k R (Jacobi-Anger: e^{j x cos t} =
/// sum_n j^n J_n(x) e^{j n t}, J_n(x) negligible for n > x + a few), so |y_k|^2 has degree
/// ~ 2 k R. Each sub-band b is therefore scanned exactly on L_b > 2 * degree equally spaced
/// directions and Fourier-interpolated (FFTW) to the output grid: ~5x fewer directions than
/// 360, fewer still for the low bands. For centro-symmetric arrays (pairs r, -r: soundmap32)
/// a pair's two phasors are conjugate, so one real cos/sin product per pair gives the beam at
/// theta and theta + 180 deg at once: another ~4x. Near-field focus scans the output grid
/// directly with complex steering vectors.
class Dsbf {
 public:
  Dsbf(const ArrayGeometry& geometry, const DsbfParams& params = {});
  ~Dsbf();
  Dsbf(Dsbf&&) noexcept;
  Dsbf& operator=(Dsbf&&) noexcept;
  Dsbf(const Dsbf&) = delete;
  Dsbf& operator=(const Dsbf&) = delete;

  const DsbfParams& params() const { return params_; }
  int mics() const { return mics_; }
  int bins() const { return params_.frame_length / 2 + 1; }
  int directions() const { return static_cast<int>(azimuths_deg_.size()); }
  int bands() const;
  const Eigen::VectorXf& azimuths_deg() const { return azimuths_deg_; }
  /// Bins [first, last] of sub-band b.
  std::pair<int, int> band_bins(int b) const;
  /// Directions scanned exactly for sub-band b (== directions() when scanned directly).
  int scan_directions(int b) const;
  /// Share of the band's bins in sub-band b (weights of SpatialSpectrum::power).
  const Eigen::VectorXf& band_weights() const { return band_weights_; }
  /// True when the centro-symmetric fast path is used.
  bool symmetric() const { return !pairs_.empty(); }

  /// Spatial spectrum of one frame's spectra (mics x bins, Stft::forward output).
  SpatialSpectrum spectrum(const Spectra& x) const;
  /// Same, written into `out` (reuses its storage: no allocation after the first call).
  void spectrum(const Spectra& x, SpatialSpectrum& out) const;
  /// Reference: band powers by direct complex steering on the output grid (double precision);
  /// slow, for tests of the coarse scan.
  Eigen::MatrixXd direct_band_power(const Spectra& x) const;

  /// Relative delays (s) of the mics for a source at this azimuth (positive = hears it earlier).
  Eigen::VectorXd delays(double azimuth_deg) const;
  /// Steering vectors e^{j w_k tau_m} (mics x bins) of a unit source at this azimuth: the
  /// spectra a point source with a flat unit spectrum at the array centre would produce.
  Spectra point_source(double azimuth_deg) const;
  /// DSBF-enhanced spectrum (all bins) toward each azimuth: rows = azimuths, cols = bins.
  Eigen::MatrixXcf enhance(const Spectra& x, const std::vector<double>& azimuths_deg) const;

 private:
  struct Band;
  struct Plans;
  void check(const Spectra& x) const;
  float bin_weight(const Spectra& x, int k) const;

  DsbfParams params_;
  int mics_ = 0;
  Eigen::Matrix3Xd rel_;  ///< mic positions relative to the array centre
  Eigen::VectorXf azimuths_deg_;
  Eigen::VectorXf band_weights_;
  std::vector<std::pair<int, int>> pairs_;  ///< antipodal mic pairs (fast path) or empty
  std::vector<Band> bands_;
  std::unique_ptr<Plans> plans_;
};

}  // namespace soundmap
