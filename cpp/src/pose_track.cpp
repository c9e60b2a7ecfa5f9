#include "soundmap/pose_track.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>

#include "soundmap/constants.hpp"

namespace soundmap {

namespace {

std::string fixed3(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.3f", v);
  return b;
}
}  // namespace

const std::vector<std::string>& PoseTrack::health_states() {
  static const std::vector<std::string> states = {"tracking", "uncertain", "lost", "ambiguous"};
  return states;
}

PoseTrack::PoseTrack(const std::vector<double>& t, const std::vector<double>& x,
                     const std::vector<double>& y, const std::vector<double>& theta,
                     const std::vector<std::string>& health) {
  if (x.size() != t.size() || y.size() != t.size() || theta.size() != t.size() ||
      (!health.empty() && health.size() != t.size())) {
    throw std::invalid_argument("PoseTrack: t, x, y, theta (and health) need one value per pose");
  }
  for (std::size_t i = 0; i < t.size(); ++i)
    add(t[i], x[i], y[i], theta[i], health.empty() ? std::string() : health[i]);
}

void PoseTrack::add(double t, double x, double y, double theta, const std::string& health) {
  if (!std::isfinite(t) || !std::isfinite(x) || !std::isfinite(y) || !std::isfinite(theta))
    throw std::invalid_argument("PoseTrack: a pose has a NaN or Inf value");
  if (!t_.empty() && !(t > t_.back())) {
    throw std::invalid_argument("PoseTrack: times must increase strictly; t = " + fixed3(t) +
                                " s is not after " + fixed3(t_.back()) + " s");
  }
  if (health.empty() != health_.empty() && !t_.empty())
    throw std::invalid_argument("PoseTrack: give a health state for every pose or for none");
  if (!health.empty()) {
    const auto& s = health_states();
    if (std::find(s.begin(), s.end(), health) == s.end())
      throw std::invalid_argument("PoseTrack: health '" + health +
                                  "' is not one of tracking, uncertain, lost, ambiguous");
    health_.push_back(health);
  }
  if (!theta_.empty()) {
    // np.unwrap: a step d with |d| >= pi gets the correction mod(d + pi, 2 pi) - pi - d.
    const double d = theta - raw_prev_;
    if (std::abs(d) >= kPi) {
      double m = std::fmod(d + kPi, kTwoPi);
      if (m != 0.0 && m < 0.0) m += kTwoPi;
      m -= kPi;
      if (m == -kPi && d > 0) m = kPi;
      correction_ += m - d;
    }
  }
  raw_prev_ = theta;
  t_.push_back(t);
  x_.push_back(x);
  y_.push_back(y);
  theta_.push_back(theta + correction_);
}

Pose2D PoseTrack::at(double t) const {
  if (t_.empty()) throw std::out_of_range("poses: the track is empty");
  if (!(t >= t_.front() - 1e-9 && t <= t_.back() + 1e-9)) {
    throw std::out_of_range("poses cover t = " + fixed3(t_.front()) + ".." + fixed3(t_.back()) +
                            " s but a frame needs t = " + fixed3(t) + " s");
  }
  const auto it = std::upper_bound(t_.begin(), t_.end(), t);
  if (it == t_.begin()) return {x_.front(), y_.front(), std::remainder(theta_.front(), kTwoPi)};
  if (it == t_.end()) return {x_.back(), y_.back(), std::remainder(theta_.back(), kTwoPi)};
  const std::size_t k = static_cast<std::size_t>(it - t_.begin()) - 1;
  // np.interp: slope * (t - t_k) + v_k.
  auto lerp = [&](const std::vector<double>& v) {
    return (v[k + 1] - v[k]) / (t_[k + 1] - t_[k]) * (t - t_[k]) + v[k];
  };
  return {lerp(x_), lerp(y_), std::remainder(lerp(theta_), kTwoPi)};
}

std::string PoseTrack::health_at(double t) const {
  if (health_.empty()) return "tracking";
  const long k = static_cast<long>(std::upper_bound(t_.begin(), t_.end(), t) - t_.begin()) - 1;
  const long last = static_cast<long>(health_.size()) - 1;
  const std::string& a = health_[static_cast<std::size_t>(std::max(k, 0L))];
  const std::string& b = health_[static_cast<std::size_t>(std::min(k + 1, last))];
  for (const char* s : {"lost", "ambiguous", "uncertain"}) {
    if (a == s || b == s) return s;
  }
  return "tracking";
}

}  // namespace soundmap
