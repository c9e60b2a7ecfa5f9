// Given poses: the array's timed poses that come with a recording (a poses CSV, a bag's /tf),
// interpolated to frame times (the pose source of `soundmap run --poses` and map_recording; the
// MRPT filter is the other, localization.hpp).
#pragma once

#include <string>
#include <vector>

#include "soundmap/tracking.hpp"

namespace soundmap {

/// Timed array poses: x, y interpolated linearly, the heading linearly on its unwrapped
/// (continuous) sequence, then wrapped to [-pi, pi]. The arithmetic is numpy's (np.unwrap,
/// np.interp), so poses match the earlier Python runs bit for bit.
class PoseTrack {
 public:
  PoseTrack() = default;
  /// All at once (health empty, or one state per pose); same checks as add().
  PoseTrack(const std::vector<double>& t, const std::vector<double>& x,
            const std::vector<double>& y, const std::vector<double>& theta,
            const std::vector<std::string>& health = {});

  /// Appends a pose; t must be after the last one. health is "" (the track then has no health
  /// column: every pose is tracking) or one of health_states(), for all poses or none.
  /// Throws std::invalid_argument saying which rule broke.
  void add(double t, double x, double y, double theta, const std::string& health = "");

  std::size_t size() const { return t_.size(); }
  double first_time() const { return t_.front(); }
  double last_time() const { return t_.back(); }
  bool has_health() const { return !health_.empty(); }

  /// The pose at t (within 1e-9 s of the covered span; std::out_of_range naming both otherwise).
  Pose2D at(double t) const;
  /// The health of the latest pose at or before t; a frame between two poses takes the worse of
  /// the two (lost > ambiguous > uncertain > tracking). Without a health column: "tracking".
  std::string health_at(double t) const;

  /// The states of a poses file's health column, in map.json's pose_health order.
  static const std::vector<std::string>& health_states();

 private:
  std::vector<double> t_, x_, y_, theta_;  ///< theta_ unwrapped (np.unwrap)
  std::vector<std::string> health_;
  double raw_prev_ = 0.0, correction_ = 0.0;
};

}  // namespace soundmap
