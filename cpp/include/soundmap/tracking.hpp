// Sound streams: categorizing per-frame (direction, label) observations from a moving robot
// (paper IV-C-1, eq. 1-3).
#pragma once

#include <Eigen/Core>
#include <deque>
#include <map>
#include <optional>
#include <string>
#include <vector>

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

struct TrackingParams {
  /// eq. (2) label weight, deg/s: a label that differs from the stream's adds epsilon to J_n
  /// (we use the penalty form eps * (1 - L), so a matching label makes joining easier).
  double epsilon = 150.0;
  double d_threshold = 600.0;   ///< D_thld, deg/s: join if J_p < D_thld (eq. 3)
  double frame_period = 0.032;  ///< s; lower bound of the Delta t of eq. (2)
  double max_dt = 0.064;        ///< s; upper bound of Delta t (see tracking.cpp)
  double time_limit = 0.5;      ///< s; a stream not observed this long ends ...
  double occlusion_deg = 15.0;  ///< ... unless predicted this close (deg) to an observed stream
  double occlusion_time_limit = 8.0;  ///< s; the longest wait of an occluded stream
  double window = 2.0;          ///< s of samples kept per stream (paper VI-A)
  double prediction_window = 0.5;  ///< s of global bearings fitted for the bearing-rate model
  int min_observations = 5;     ///< streams with fewer samples are not put on the map
  /// An observation that is not joined but lies within this angle (deg) of the predicted
  /// direction of a stream with >= min_observations starts no new stream (it is dropped, id -1).
  /// 0: the stream's own gate, D_thld * dt; < 0: never drop.
  double duplicate_gate_deg = 12.0;
  /// deg; an observation further than this from a stream's prediction never joins it, whatever
  /// the gap (D_thld * max_dt alone allows 38 deg after a 64-ms gap). <= 0: no cap.
  double max_join_deg = 15.0;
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
