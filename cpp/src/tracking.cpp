#include "soundmap/tracking.hpp"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <limits>
#include <stdexcept>
#include <string>

#include "soundmap/constants.hpp"
#include "soundmap/triangulation.hpp"  // wrap_angle

namespace soundmap {

namespace {

constexpr double kRadToDeg = 180.0 / kPi;

bool is_unknown(const std::string& label) { return label.empty() || label == "unknown"; }

// Minimum-cost assignment of every row to a distinct column (rows <= cols), O(n^2 m)
// Hungarian method with potentials. cost is rows x cols, row-major. Returns the column of each row.
std::vector<int> hungarian(const std::vector<double>& cost, int rows, int cols) {
  const double inf = std::numeric_limits<double>::infinity();
  std::vector<double> u(static_cast<size_t>(rows) + 1, 0.0), v(static_cast<size_t>(cols) + 1, 0.0);
  std::vector<int> p(static_cast<size_t>(cols) + 1, 0), way(static_cast<size_t>(cols) + 1, 0);
  for (int i = 1; i <= rows; ++i) {
    p[0] = i;
    int j0 = 0;
    std::vector<double> minv(static_cast<size_t>(cols) + 1, inf);
    std::vector<char> used(static_cast<size_t>(cols) + 1, 0);
    do {
      used[static_cast<size_t>(j0)] = 1;
      const int i0 = p[static_cast<size_t>(j0)];
      double delta = inf;
      int j1 = 0;
      for (int j = 1; j <= cols; ++j) {
        if (used[static_cast<size_t>(j)]) continue;
        const double cur = cost[static_cast<size_t>((i0 - 1) * cols + (j - 1))] -
                           u[static_cast<size_t>(i0)] - v[static_cast<size_t>(j)];
        if (cur < minv[static_cast<size_t>(j)]) {
          minv[static_cast<size_t>(j)] = cur;
          way[static_cast<size_t>(j)] = j0;
        }
        if (minv[static_cast<size_t>(j)] < delta) {
          delta = minv[static_cast<size_t>(j)];
          j1 = j;
        }
      }
      for (int j = 0; j <= cols; ++j) {
        if (used[static_cast<size_t>(j)]) {
          u[static_cast<size_t>(p[static_cast<size_t>(j)])] += delta;
          v[static_cast<size_t>(j)] -= delta;
        } else {
          minv[static_cast<size_t>(j)] -= delta;
        }
      }
      j0 = j1;
    } while (p[static_cast<size_t>(j0)] != 0);
    do {
      const int j1 = way[static_cast<size_t>(j0)];
      p[static_cast<size_t>(j0)] = p[static_cast<size_t>(j1)];
      j0 = j1;
    } while (j0 != 0);
  }
  std::vector<int> col_of_row(static_cast<size_t>(rows), -1);
  for (int j = 1; j <= cols; ++j) {
    if (p[static_cast<size_t>(j)] > 0) col_of_row[static_cast<size_t>(p[static_cast<size_t>(j)] - 1)] = j - 1;
  }
  return col_of_row;
}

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
  // A young stream (short span) has too noisy a slope: predict its mean bearing instead.
  const double var = stt / sw - (st / sw) * (st / sw);
  if (sw < 4.0 || var < 0.01 * prediction_window * prediction_window) {
    return wrap_angle(last.bearing + sa / sw);
  }
  const double slope = (sta / sw - (st / sw) * (sa / sw)) / var;
  const double offset = sa / sw - slope * st / sw;
  // The rate is extrapolated at most one prediction window ahead (a long-hidden stream would
  // otherwise drift away from its sound).
  return wrap_angle(last.bearing + offset + slope * std::min(t - last.t, prediction_window));
}

StreamTracker::StreamTracker(const TrackingParams& params) : params_(params) {
  if (!(params_.frame_period > 0.0) || params_.max_dt < params_.frame_period) {
    throw std::invalid_argument("tracking: need 0 < frame_period <= max_dt");
  }
  if (!(params_.time_limit > 0.0) || !(params_.window > 0.0)) {
    throw std::invalid_argument("tracking: time_limit and window must be > 0");
  }
  // Values that silently disable eq. (2)-(3): nothing could ever join a stream.
  if (!(params_.d_threshold > 0.0)) {
    throw std::invalid_argument("tracking.d_threshold must be > 0 deg/s (got " +
                                std::to_string(params_.d_threshold) + ")");
  }
  if (!(params_.epsilon >= 0.0)) {
    throw std::invalid_argument("tracking.epsilon must be >= 0 deg/s (got " +
                                std::to_string(params_.epsilon) + ")");
  }
  if (!(params_.prediction_window > 0.0) || params_.min_observations < 1) {
    throw std::invalid_argument(
        "tracking.prediction_window must be > 0 and tracking.min_observations >= 1");
  }
}

const SoundStream* StreamTracker::find_live(int id) const {
  for (const auto& s : live_) {
    if (s.id == id) return &s;
  }
  return nullptr;
}

void StreamTracker::merge(int into, int from) {
  auto a = std::find_if(live_.begin(), live_.end(), [&](const SoundStream& s) { return s.id == into; });
  auto b = std::find_if(live_.begin(), live_.end(), [&](const SoundStream& s) { return s.id == from; });
  if (a == live_.end() || b == live_.end() || a == b) {
    throw std::invalid_argument("tracking: merge needs two distinct live streams");
  }
  std::deque<StreamSample> merged;
  std::merge(a->samples.begin(), a->samples.end(), b->samples.begin(), b->samples.end(),
             std::back_inserter(merged),
             [](const StreamSample& p, const StreamSample& q) { return p.t < q.t; });
  a->samples = std::move(merged);
  for (const auto& [label, count] : b->votes) a->votes[label] += count;
  a->observations += b->observations;
  a->first_seen = std::min(a->first_seen, b->first_seen);
  a->last_seen = std::max(a->last_seen, b->last_seen);
  live_.erase(b);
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
  ended_.clear();  // bounded memory: only the streams this update ends
  // Streams silent for time_limit end: the sound is gone (paper IV-C-1) -- unless the stream is
  // occluded: its predicted direction lies within occlusion_deg of a stream that is being
  // observed, where the front end cannot separate two sounds; it then waits (up to
  // occlusion_time_limit) instead of ending and coming back as a new stream (a split).
  auto occluded = [&](const SoundStream& s) {
    if (params_.occlusion_deg <= 0.0 || t - s.last_seen > params_.occlusion_time_limit) {
      return false;
    }
    const double mine = s.predict_bearing(t, pose, params_.prediction_window);
    for (const Observation& o : obs) {  // a detection of this frame covers it
      if (std::abs(wrap_angle(mine - pose.theta - o.azimuth)) * kRadToDeg < params_.occlusion_deg) {
        return true;
      }
    }
    for (const SoundStream& o : live_) {
      if (&o == &s || t - o.last_seen > params_.time_limit) continue;
      const double theirs = o.predict_bearing(t, pose, params_.prediction_window);
      if (std::abs(wrap_angle(mine - theirs)) * kRadToDeg < params_.occlusion_deg) return true;
    }
    return false;
  };
  std::vector<char> end(live_.size(), 0);
  for (size_t k = 0; k < live_.size(); ++k) {
    end[k] = t - live_[k].last_seen > params_.time_limit && !occluded(live_[k]);
  }
  size_t index_of = 0;
  for (auto it = live_.begin(); it != live_.end(); ++index_of) {
    if (end[index_of]) {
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
  const int n_obs = static_cast<int>(obs.size());
  const int n_streams = static_cast<int>(live_.size());
  // Columns: the live streams, then one 'new stream' column per observation costing D_thld,
  // so an observation joins a stream only if J_p < D_thld (eq. 3). Pairs at or above D_thld are
  // forbidden (a cost larger than any feasible total).
  const int cols = n_streams + n_obs;
  const double forbidden = 1e6 * params_.d_threshold * (n_obs + 1);
  std::vector<double> cost(static_cast<size_t>(n_obs) * static_cast<size_t>(cols), forbidden);
  std::vector<char> in_gate(obs.size(), 0);  // within duplicate_gate_deg of a prediction
  for (int n = 0; n < n_streams; ++n) {
    const SoundStream& s = live_[static_cast<size_t>(n)];
    const double predicted =
        wrap_angle(s.predict_bearing(t, pose, params_.prediction_window) - pose.theta);
    const double dt = std::clamp(t - s.last_seen, params_.frame_period, params_.max_dt);
    const std::string stream_label = s.label();
    const double dup_gate =
        params_.duplicate_gate_deg == 0.0 ? params_.d_threshold * dt : params_.duplicate_gate_deg;
    for (int m = 0; m < n_obs; ++m) {
      const Observation& o = obs[static_cast<size_t>(m)];
      const double dtheta = std::abs(wrap_angle(o.azimuth - predicted)) * kRadToDeg;
      // L = 1 for the same label; an unidentified label is neutral (no penalty either way).
      const bool mismatch =
          !is_unknown(o.label) && !is_unknown(stream_label) && o.label != stream_label;
      const double j = dtheta / dt + (mismatch ? params_.epsilon : 0.0);
      const bool capped = params_.max_join_deg > 0.0 && dtheta >= params_.max_join_deg;
      if (j < params_.d_threshold && !capped) cost[static_cast<size_t>(m * cols + n)] = j;
      if (s.observations >= params_.min_observations && dtheta < dup_gate) {
        in_gate[static_cast<size_t>(m)] = 1;
      }
    }
  }
  for (int m = 0; m < n_obs; ++m) {
    cost[static_cast<size_t>(m * cols + n_streams + m)] = params_.d_threshold;
  }
  // eq. (3) argmin, made joint: one observation per stream per frame, minimising the frame's
  // total J (a greedy argmin lets one mislabelled observation push the right one off its
  // stream when two sounds are close).
  std::vector<int> stream_of_obs(obs.size(), -1);
  if (n_obs > 0) {
    const std::vector<int> col = hungarian(cost, n_obs, cols);
    for (int m = 0; m < n_obs; ++m) {
      const int c = col[static_cast<size_t>(m)];
      if (c >= 0 && c < n_streams && cost[static_cast<size_t>(m * cols + c)] < forbidden) {
        stream_of_obs[static_cast<size_t>(m)] = c;
      }
    }
  }

  std::vector<int> ids(obs.size(), -1);
  for (size_t m = 0; m < obs.size(); ++m) {
    size_t index;
    if (stream_of_obs[m] >= 0) {
      index = static_cast<size_t>(stream_of_obs[m]);
    } else if (in_gate[m]) {
      // Close to an established stream's predicted direction but not joined (the stream took a better
      // observation this frame, or the label disagreed): a second detection of a tracked sound,
      // not a new one -- starting a stream here makes two streams share one sound. Dropped.
      continue;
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
