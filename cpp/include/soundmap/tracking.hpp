// Sound streams: categorizing per-frame (direction, label) observations from a moving robot
// (paper IV-C-1, eq. 1-3).
#pragma once

#include <Eigen/Core>
#include <deque>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "soundmap/params.hpp"

namespace soundmap {

/// Robot (array centre) pose in the map frame: x, y in m, theta in rad (counter-clockwise).
struct Pose2D {
  double x = 0.0, y = 0.0, theta = 0.0;
};

/// s_m(t) of eq. (1): one localized and identified sound in one frame.
struct Observation {
  double azimuth = 0.0;  ///< rad, robot frame (x forward, counter-clockwise)
  std::string label;     ///< PCMs label; "" or "unknown" = not identified
  double power = 0.0;
  std::vector<float> distances;  ///< PCMs distance (nats) to every model; may be empty
};

/// An observation once it belongs to a stream, with the robot pose it was made from.
struct StreamSample {
  double t = 0.0;
  Pose2D pose;
  double azimuth = 0.0;  ///< rad, robot frame
  double bearing = 0.0;  ///< rad, map frame (= pose.theta + azimuth, wrapped)
  std::string label;
  double power = 0.0;
};

/// eq. (2)-(3) of the paper (IV-C-1): J_n = |theta_m - theta_hat_n| / dt + epsilon * (1 - L).
#define SOUNDMAP_TRACKING_PARAMS(X)                                                              \
  X(double, epsilon, 150.0, "", "deg/s", 0.0, kInf,                                            \
    "eq. (2) label weight: added to J_n when the labels differ (penalty form eps * (1 - L), "  \
    "so a matching label makes joining easier; an 'unknown' label costs nothing)")             \
  X(double, d_threshold, 600.0, "", "deg/s", 0.0, kInf,                                        \
    "D_thld: join if J_p < D_thld (eq. 3)")                                                    \
  X(double, frame_period, 0.032, "", "s", 0.0, kInf,                                           \
    "lower bound of dt in eq. (2) (one 512-sample hop)")                                       \
  X(double, max_dt, 0.064, "", "s", 0.0, kInf,                                                 \
    "upper bound of dt: a stale stream must not capture others")                               \
  X(double, time_limit, 0.5, "", "s", 0.0, kInf,                                               \
    "a stream not observed this long ends, unless occluded")                                   \
  X(double, occlusion_deg, 15.0, "", "deg", -kInf, kInf,                                       \
    "a stream predicted this close to an observed stream waits (occluded) instead of ending")  \
  X(double, occlusion_time_limit, 8.0, "", "s", 0.0, kInf,                                     \
    "the longest wait of an occluded stream (0 = off)")                                        \
  X(double, window, 2.0, "", "s", 0.0, kInf, "observations kept per stream (paper VI-A)")      \
  X(double, prediction_window, 0.5, "", "s", 0.0, kInf,                                        \
    "global bearings fitted for the direction prediction")                                     \
  X(int, min_observations, 5, "", "", 0.0, kInf, "streams with fewer observations stay off the map") \
  X(double, duplicate_gate_deg, 12.0, "", "deg", -kInf, kInf,                                  \
    "an unjoined observation this close to an established stream's prediction is a second "   \
    "detection of it and is dropped; 0 = the stream's own gate D_thld * dt, < 0 = never drop") \
  X(double, max_join_deg, 15.0, "", "deg", -kInf, kInf,                                        \
    "an observation further than this from a stream's prediction never joins it, whatever "   \
    "the gap (D_thld * max_dt alone allows 38 deg after a 64-ms gap); <= 0 = no cap")

struct TrackingParams {
  SOUNDMAP_PARAMS(TrackingParams, SOUNDMAP_TRACKING_PARAMS)
};

/// One tracked sound (paper's 'stream'): its recent samples, label votes and motion model.
struct SoundStream {
  int id = 0;
  double first_seen = 0.0;
  double last_seen = 0.0;
  int observations = 0;                ///< total samples ever joined
  std::map<std::string, int> votes;    ///< label -> count over the whole stream
  std::deque<StreamSample> samples;    ///< the last `window` seconds, oldest first
  /// Triangulated source position from the last map update, used to predict the direction
  /// (static sources at finite distance: the bearing then changes as the robot translates).
  std::optional<Eigen::Vector2d> position_hint;

  /// l-hat_n: majority label; "unknown" only when nothing else was voted.
  std::string label() const;
  /// theta-hat_n(t) in the map frame for a robot at `pose` at time t.
  double predict_bearing(double t, const Pose2D& pose, double prediction_window) const;
};

/// eq. (2)-(3) with one observation per stream per frame.
class StreamTracker {
 public:
  explicit StreamTracker(const TrackingParams& params = {});
  const TrackingParams& params() const { return params_; }

  /// Joins each observation to a stream (or starts one); ends streams silent for time_limit.
  /// Returns the stream id of every observation, in input order (-1: dropped). Times must not decrease.
  std::vector<int> update(double t, const Pose2D& pose, const std::vector<Observation>& obs);

  const std::vector<SoundStream>& live() const { return live_; }
  /// Streams ended by the last update(), whole. Only those: a run of hours ends thousands, and
  /// their sample windows are what the tracker would otherwise keep forever (SoundMap keeps
  /// each one's last estimate in its history).
  const std::vector<SoundStream>& ended() const { return ended_; }
  /// Ids of the streams ended by the last update() (the streams of ended()).
  const std::vector<int>& just_ended() const { return just_ended_; }
  const SoundStream* find_live(int id) const;
  /// Moves stream `from` into stream `into` (samples by time, votes, counts); `from` vanishes
  /// without entering the history. Used when two streams turn out to be one sound.
  void merge(int into, int from);
  /// Sets the triangulated position a live stream's direction is predicted from (or clears it).
  void set_position_hint(int id, std::optional<Eigen::Vector2d> position);

 private:
  TrackingParams params_;
  std::vector<SoundStream> live_;
  std::vector<SoundStream> ended_;
  std::vector<int> just_ended_;
  int next_id_ = 0;
  double last_t_ = -1e300;
};

}  // namespace soundmap
