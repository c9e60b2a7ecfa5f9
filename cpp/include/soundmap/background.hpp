// The background of the spatial spectrum (issue #15): per sub-band, the level of the diffuse
// field and noise floor that a point source's main lobe must rise above, tracked over frames.
// MLF's acceptance test compares a peak with this level instead of with the strongest
// detection of the frame, so a weak source is found when it stands out of the background,
// however loud its neighbour. Plain data in and out; the state is explicit (reset()).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "soundmap/dsbf.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// Background spatial spectrum; config section [frontend].
#define SOUNDMAP_BACKGROUND_PARAMS(X)                                                            \
  X(double, background_quantile, 0.5, "", "", 0.0, 1.0,                                        \
    "a frame's background level in each band: this quantile of its spatial spectrum over "     \
    "azimuth (0.5 = median: robust to the lobes of a few sources, which cover a minority of "  \
    "directions)")                                                                             \
  X(double, background_time_constant, 0.15, "", "s", 0.0, kInf,                                \
    "the level is tracked by exponential smoothing of the frame levels with this time "        \
    "constant; a frame louder than the track takes over at once (a loud onset raises its own " \
    "reverberation in that frame), so the tail of a loud passage keeps the level up after it " \
    "(development scenes of real clips: false detections 6.5 % at 0, 5.0 % at 0.15 s, 4.2 % " \
    "at 0.5 s with 2 sources); 0 = each frame alone (stateless)")                              \
  X(double, frame_period, 0.032, "-", "s", 0.0, kInf,                                          \
    "time between frames; the front-end sets it from its StftParams (hop / rate)")

struct BackgroundParams {
  SOUNDMAP_PARAMS(BackgroundParams, SOUNDMAP_BACKGROUND_PARAMS)
};

class BackgroundSpectrum {
 public:
  explicit BackgroundSpectrum(const BackgroundParams& params = {});

  /// The background level of one frame alone (per band), without touching the track.
  static Eigen::VectorXf frame_level(const SpatialSpectrum& spectrum, double quantile);
  /// Folds one frame into the track; returns the tracked level per band (same units as
  /// SpatialSpectrum::band_power).
  const Eigen::VectorXf& update(const SpatialSpectrum& spectrum);
  /// Forget the history (a new recording or stream).
  void reset() { level_.resize(0); }
  /// The tracked level per band; empty before the first update().
  const Eigen::VectorXf& level() const { return level_; }
  const BackgroundParams& params() const { return params_; }

 private:
  BackgroundParams params_;
  float keep_ = 0.0f;  ///< share of the previous track kept per frame: exp(-period / tau)
  Eigen::VectorXf level_;
};

}  // namespace soundmap
