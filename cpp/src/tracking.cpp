#include "soundmap/tracking.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <tuple>

#include "soundmap/triangulation.hpp"  // wrap_angle

namespace soundmap {

namespace {

constexpr double kRadToDeg = 180.0 / M_PI;

bool is_unknown(const std::string& label) { return label.empty() || label == "unknown"; }

}  // namespace

std::string SoundStream::label() const {
  std::string best = "unknown";
  int best_count = 0;
  for (const auto& [label, count] : votes) {
    if (!is_unknown(label) && count > best_count) {
      best = label;
      best_count = count;
    }
  }
  return best;
}

double SoundStream::predict_bearing(double t, const Pose2D& pose,
                                    double prediction_window) const {
  if (position_hint) {
    // A static source at a known point: the bearing follows from the robot's own position.
    return std::atan2(position_hint->y() - pose.y, position_hint->x() - pose.x);
  }
  const StreamSample& last = samples.back();
  // Otherwise the global bearing's rate (from the robot's translation) is fitted over the
  // last prediction_window seconds, unwrapped about the newest bearing, and extrapolated.
  double sw = 0.0, st = 0.0, sa = 0.0, stt = 0.0, sta = 0.0;
  for (auto it = samples.rbegin(); it != samples.rend(); ++it) {
    if (last.t - it->t > prediction_window) break;
    const double dt = it->t - last.t;
    const double da = wrap_angle(it->bearing - last.bearing);
    sw += 1.0;
    st += dt;
    sa += da;
    stt += dt * dt;
    sta += dt * da;
  }
  if (sw < 3.0) return last.bearing;
  const double var = stt / sw - (st / sw) * (st / sw);
  if (var < 1e-6) return wrap_angle(last.bearing + sa / sw);
  const double slope = (sta / sw - (st / sw) * (sa / sw)) / var;
  const double offset = sa / sw - slope * st / sw;
  return wrap_angle(last.bearing + offset + slope * (t - last.t));
}

StreamTracker::StreamTracker(const TrackingParams& params) : params_(params) {
  if (!(params_.frame_period > 0.0) || params_.max_dt < params_.frame_period) {
    throw std::invalid_argument("tracking: need 0 < frame_period <= max_dt");
  }
  if (!(params_.time_limit > 0.0) || !(params_.window > 0.0)) {
    throw std::invalid_argument("tracking: time_limit and window must be > 0");
  }
}

const SoundStream* StreamTracker::find_live(int id) const {
  for (const auto& s : live_) {
    if (s.id == id) return &s;
  }
  return nullptr;
}

void StreamTracker::set_position_hint(int id, std::optional<Eigen::Vector2d> position) {
  for (auto& s : live_) {
    if (s.id == id) s.position_hint = position;
  }
}

std::vector<int> StreamTracker::update(double t, const Pose2D& pose,
                                       const std::vector<Observation>& obs) {
  if (t < last_t_) throw std::invalid_argument("tracking: time went backwards");
  last_t_ = t;
  just_ended_.clear();
  // Streams silent for time_limit end: the sound is gone (paper IV-C-1).
  for (auto it = live_.begin(); it != live_.end();) {
    if (t - it->last_seen > params_.time_limit) {
      just_ended_.push_back(it->id);
      ended_.push_back(std::move(*it));
      it = live_.erase(it);
    } else {
      ++it;
    }
  }

  // eq. (2) for every (stream, observation) pair. Delta t is the stream's gap, clamped: below
  // by the frame period, above by max_dt -- the prediction already follows the robot's motion,
  // so its error is measurement noise that does not grow with the gap, and dividing by a long
  // gap would let a stale stream capture another sound's observation.
  struct Candidate {
    double j;
    size_t stream, obs;
  };
  std::vector<Candidate> candidates;
  candidates.reserve(live_.size() * obs.size());
  for (size_t n = 0; n < live_.size(); ++n) {
    const SoundStream& s = live_[n];
    const double predicted =
        wrap_angle(s.predict_bearing(t, pose, params_.prediction_window) - pose.theta);
    const double dt = std::clamp(t - s.last_seen, params_.frame_period, params_.max_dt);
    const std::string stream_label = s.label();
    for (size_t m = 0; m < obs.size(); ++m) {
      const double dtheta = std::abs(wrap_angle(obs[m].azimuth - predicted)) * kRadToDeg;
      // L = 1 for the same label; an unidentified label is neutral (no penalty either way).
      const bool mismatch = !is_unknown(obs[m].label) && !is_unknown(stream_label) &&
                            obs[m].label != stream_label;
      const double j = dtheta / dt + (mismatch ? params_.epsilon : 0.0);
      if (j < params_.d_threshold) candidates.push_back({j, n, m});
    }
  }
  // eq. (3) argmin, without duplicates: greedy on ascending J (optimal for the well-separated
  // case and cheap for the few streams of a frame).
  std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
    return std::tie(a.j, a.stream, a.obs) < std::tie(b.j, b.stream, b.obs);
  });
  std::vector<int> stream_of_obs(obs.size(), -1);
  std::vector<char> stream_taken(live_.size(), 0);
  for (const Candidate& c : candidates) {
    if (stream_taken[c.stream] || stream_of_obs[c.obs] >= 0) continue;
    stream_taken[c.stream] = 1;
    stream_of_obs[c.obs] = static_cast<int>(c.stream);
  }

  std::vector<int> ids(obs.size(), -1);
  for (size_t m = 0; m < obs.size(); ++m) {
    size_t index;
    if (stream_of_obs[m] >= 0) {
      index = static_cast<size_t>(stream_of_obs[m]);
    } else {  // J_p >= D_thld: a new stream
      SoundStream s;
      s.id = next_id_++;
      s.first_seen = t;
      live_.push_back(std::move(s));
      index = live_.size() - 1;
    }
    SoundStream& s = live_[index];
    StreamSample sample;
    sample.t = t;
    sample.pose = pose;
    sample.azimuth = obs[m].azimuth;
    sample.bearing = wrap_angle(pose.theta + obs[m].azimuth);
    sample.label = obs[m].label.empty() ? "unknown" : obs[m].label;
    sample.power = obs[m].power;
    ++s.votes[sample.label];
    s.samples.push_back(std::move(sample));
    s.last_seen = t;
    ++s.observations;
    while (!s.samples.empty() && t - s.samples.front().t > params_.window + 1e-9) {
      s.samples.pop_front();
    }
    ids[m] = s.id;
  }
  return ids;
}

}  // namespace soundmap
