// Main-Lobe Fitting (MLF, paper III-A and its ref. [8]): find point sources in the spatial
// spectrum by fitting the array's own main lobe at peaks, rejecting deformed peaks.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "soundmap/dsbf.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// The array's DSBF response to a unit point source (flat spectrum within each sub-band), per
/// sub-band and per steering direction of the output grid: soundmap32 is not rotationally
/// symmetric, so the lobe is computed honestly for every direction, not shifted from one.
/// Stored relative to the source: pattern(b, s)[o] = response at azimuth s + o (grid steps).
class MainLobeModel {
 public:
  explicit MainLobeModel(const Dsbf& dsbf);

  int bands() const { return bands_; }
  int directions() const { return dirs_; }
  /// Response of band b for a source at grid direction s, at offset o (any integer, wraps).
  float at(int b, int s, int o) const;
  /// Same at a fractional offset (cubic Catmull-Rom between grid steps): the sub-grid shift of
  /// the lobe for a source at s + delta is at(b, s, x - delta).
  float at(int b, int s, double x) const;
  /// The whole pattern of band b for direction s (directions() values, offset 0 first).
  const float* row(int b, int s) const { return rel_.data() + (static_cast<Eigen::Index>(b) * dirs_ + s) * dirs_; }
  /// First nulls of band b's main lobe for direction s: offsets (grid steps) to the first local
  /// minimum on the left (negative side) and on the right.
  int null_left(int b, int s) const { return null_left_(b, s); }
  int null_right(int b, int s) const { return null_right_(b, s); }

 private:
  int bands_ = 0, dirs_ = 0;
  /// Row-major (bands * dirs) x dirs: row b * dirs + s, column o.
  Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> rel_;
  Eigen::MatrixXi null_left_, null_right_;
};

/// Main-lobe fitting (MLF, paper III-A); config section [frontend].
#define SOUNDMAP_MLF_PARAMS(X)                                                                   \
  X(int, max_sources, 6, "", "", 1.0, kInf, "MLF stops after this many detections per frame")  \
  X(double, min_peak_to_floor, 0.0, "", "", 0.0, kInf,                                         \
    "a detection's fitted height over the background level (BackgroundSpectrum, bin-weighted " \
    "over bands): the acceptance test against the diffuse field and noise floor (issue #15); " \
    "MLF stops at the first peak below it; 0 = off (the default: room models trained on its "  \
    "frames labelled worse, README 'Weak sources'); 1.2 with power_floor_db = weak_floor_db "  \
    "= 30 and min_peak_to_background = 1.3 is the measured background preset")               \
  X(double, power_floor_db, 7.0, "", "dB", 0.0, kInf,                                          \
    "peaks below (strongest detection - this) must also ... (30 = off: the background test "   \
    "decides)")                                                                                \
  X(double, weak_max_fit_residual, 0.1, "", "", 0.0, kInf,                                     \
    "... fit the main lobe this well (a clean lobe) ...")                                      \
  X(double, weak_floor_db, 7.0, "", "dB", 0.0, kInf,                                           \
    "... and be above (strongest - this); <= power_floor_db = tier off (in reverberant rooms "  \
    "wall reflections are clean lobes too: 12 dB raised spurious to 18 %)")                    \
  X(double, max_fit_residual, 0.2, "", "", 0.0, kInf,                                          \
    "MLF rejects peaks whose normalised misfit exceeds this (0.3 found more weak sources on "   \
    "the development scenes, but the chain's streams got worse: issue #15's report)")          \
  X(double, min_separation_deg, 8.0, "", "deg", 0.0, 360.0,                                    \
    "no two detections of one frame closer than this")                                         \
  X(double, min_peak_to_background, 2.0, "", "", 0.0, kInf,                                    \
    "fitted lobe height over the fitted background under it (local, within the fit window): "  \
    "reverberant reflections sit on the diffuse background (reverberant tests: spurious "      \
    "11 % -> ~6 % at 2); it dropped most weak sources in reverberation (issue #15): 1.3 in "   \
    "the background preset")                                                                   \
  X(double, max_window_deg, 20.0, "", "deg", 0.0, 180.0,                                       \
    "fit window half-width cap per band: the main lobe between its first nulls, capped so "    \
    "the wide 700 Hz lobe does not swallow a neighbouring source 30 deg away")                 \
  X(int, max_candidates, 16, "", "", 1.0, kInf, "peaks MLF examines per frame (accepted or rejected)")

struct MlfParams {
  SOUNDMAP_PARAMS(MlfParams, SOUNDMAP_MLF_PARAMS)
};

/// One located point source (paper III-A): azimuth in the robot frame (deg, 0..360),
/// the fitted peak height (SpatialSpectrum units) and the normalised fit residual.
#define SOUNDMAP_DETECTION_FIELDS(X)                                                              \
  X(double, azimuth_deg, 0.0, "deg, robot frame, 0..360")                                         \
  X(double, peak, 0.0, "fitted peak height (spatial-spectrum units)")                             \
  X(double, power, 0.0, "set by the front-end: DSBF output power toward the source")              \
  X(double, fit_residual, 0.0, "normalised misfit of the main-lobe model")                        \
  X(double, background, 0.0, "fitted spatial-spectrum level under the lobe (same units as peak)")

struct Detection {
  SOUNDMAP_FIELDS(Detection, SOUNDMAP_DETECTION_FIELDS)
};

/// Why MLF kept or dropped one peak it examined (MainLobeFitter::explain): diagnostics of the
/// acceptance tests, in the order MLF applies them.
#define SOUNDMAP_MLF_CANDIDATE_FIELDS(X)                                                        \
  X(double, azimuth_deg, 0.0, "deg, the examined peak (pass-1 position)")                      \
  X(double, height, 0.0, "pass-1 fitted height (spatial-spectrum units)")                      \
  X(double, residual, 1.0, "pass-1 normalised misfit")                                         \
  X(double, refit_height, 0.0, "pass-2 height, refitted alone (0 if pass 1 dropped it)")       \
  X(double, refit_residual, 1.0, "pass-2 misfit")                                              \
  X(double, background, 0.0, "pass-2 fitted level under the lobe")                             \
  X(std::string, outcome, "",                                                                  \
    "detected | stop_floor (below min_peak_to_floor or the power floor: MLF stopped here) | "  \
    "zero | deformed (pass-1 misfit) | floor (fitted height below min_peak_to_floor) | misfit " \
    "(pass-2) | background (min_peak_to_background) | weak_tier")

struct MlfCandidate {
  SOUNDMAP_FIELDS(MlfCandidate, SOUNDMAP_MLF_CANDIDATE_FIELDS)
};

/// MLF: at the highest remaining peak, fit the main-lobe model band by band (amplitude and
/// background by least squares, position refined below the grid step); the residual is the
/// peak-weighted mean over bands of 1 - R^2 within the fit windows. A peak that fits is a
/// detection and its whole pattern (main lobe and side-lobes, every band) is subtracted, so
/// weaker sources emerge; one that does not (reflections, two merged sources) is masked and
/// not reported. Repeats up to max_sources while peaks rise above the background level
/// (min_peak_to_floor times BackgroundSpectrum's level): a source is sought however far below
/// the strongest it is, as long as it stands out of the diffuse field and noise.
///
/// Why per band: the main lobe is ~4x wider at 700 Hz than at 3 kHz, so one broadband model
/// would depend on each source's spectrum; per band the model is the array's response to a
/// flat spectrum, which a whitened spatial spectrum (DsbfParams::whitening) matches.
class MainLobeFitter {
 public:
  /// Builds the main-lobe model of this DSBF (its geometry, grid and sub-bands).
  explicit MainLobeFitter(const Dsbf& dsbf, const MlfParams& params = {});

  /// Detections strongest first. `floor`: the background level per band (BackgroundSpectrum);
  /// empty = this frame's own (BackgroundSpectrum::frame_level at the median).
  std::vector<Detection> fit(const SpatialSpectrum& spectrum,
                             const Eigen::VectorXf& floor = {}) const;
  /// Every peak fit() examined and what became of it (same computation, for diagnostics).
  std::vector<MlfCandidate> explain(const SpatialSpectrum& spectrum,
                                    const Eigen::VectorXf& floor = {}) const;

  const MlfParams& params() const { return params_; }
  const MainLobeModel& model() const { return model_; }

 private:
  struct Fit;
  struct Window;
  using BandMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  /// Fit windows of every band around grid direction s (model and residual copied out once).
  std::vector<Window> windows(const BandMatrix& residual, int s) const;
  Fit fit_at(const std::vector<Window>& w, double delta) const;
  struct Candidate;
  BandMatrix pattern(int s, double delta, const Eigen::VectorXf& amplitude) const;
  std::vector<Detection> run(const SpatialSpectrum& spectrum, const Eigen::VectorXf& floor,
                             std::vector<MlfCandidate>* trace) const;

  MainLobeModel model_;
  Eigen::VectorXf band_weights_;
  double step_;
  MlfParams params_;
};

}  // namespace soundmap
