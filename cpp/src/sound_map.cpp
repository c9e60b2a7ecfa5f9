#include "soundmap/sound_map.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <optional>

namespace soundmap {

SoundMap::SoundMap(const TrackingParams& tracking, const TriangulationParams& triangulation,
                   const FusionParams& fusion)
    : tracker_(tracking), triangulator_(triangulation), fusion_(fusion) {}

void SoundMap::estimate_stream(const SoundStream& s, MappedSource& out) {
  const double t0 = t_ - triangulator_.params().window - 1e-9;
  Eigen::Index n = 0;
  for (const StreamSample& q : s.samples) n += q.t >= t0;
  x_.resize(n);
  y_.resize(n);
  phi_.resize(n);
  Eigen::Index k = 0;
  for (const StreamSample& q : s.samples) {
    if (q.t < t0) continue;
    x_[k] = q.pose.x;
    y_[k] = q.pose.y;
    phi_[k] = q.bearing;
    ++k;
  }
  out.id = s.id;
  out.label = s.label();
  out.votes = s.votes;
  out.first_seen = s.first_seen;
  out.last_seen = s.last_seen;
  out.observations = s.observations;
  out.origin = Eigen::Vector2d(s.samples.back().pose.x, s.samples.back().pose.y);
  out.estimate = triangulator_.estimate(x_, y_, phi_, static_cast<std::uint64_t>(s.id) + 1);
  const SourceEstimate& e = out.estimate;
  // The position feeds the next frame's direction prediction (tracking with robot motion).
  tracker_.set_position_hint(s.id, e.kind == EstimateKind::Position
                                       ? std::optional<Eigen::Vector2d>(e.position)
                                       : std::nullopt);
  if (!fusion_.enabled || e.kind != EstimateKind::Position) return;
  auto it = last_fused_t_.find(s.id);
  if (it != last_fused_t_.end() && t_ - it->second < fusion_.interval - 1e-9) return;
  last_fused_t_[s.id] = t_;
  // Information-form fusion of estimates from disjoint windows of one static source.
  const Eigen::Matrix2d info_new = e.covariance.inverse();
  if (!out.has_fused) {
    out.fused_position = e.position;
    out.fused_covariance = e.covariance;
  } else {
    const Eigen::Matrix2d info_old = out.fused_covariance.inverse();
    const Eigen::Matrix2d cov = (info_old + info_new).inverse();
    out.fused_position = cov * (info_old * out.fused_position + info_new * e.position);
    out.fused_covariance = cov;
  }
  out.has_fused = true;
  ++out.fused_count;
}

std::vector<int> SoundMap::update(double t, const Pose2D& pose,
                                  const std::vector<Observation>& obs) {
  t_ = t;
  std::vector<int> ids = tracker_.update(t, pose, obs);
  const int min_obs = tracker_.params().min_observations;
  for (int id : tracker_.just_ended()) {
    auto it = state_.find(id);
    if (it != state_.end()) {
      if (it->second.observations >= min_obs) history_.push_back(std::move(it->second));
      state_.erase(it);
    }
    last_fused_t_.erase(id);
  }
  sources_.clear();
  // Table I loop over streams.
  for (const SoundStream& s : tracker_.live()) {
    MappedSource& out = state_[s.id];
    if (s.last_seen == t || out.observations == 0) {
      estimate_stream(s, out);
    } else {
      // Not observed this frame: keep its last estimate (same window data until it ends).
      out.last_seen = s.last_seen;
    }
    if (out.observations >= min_obs) sources_.push_back(out);
  }
  std::sort(sources_.begin(), sources_.end(),
            [](const MappedSource& a, const MappedSource& b) { return a.id < b.id; });
  return ids;
}

}  // namespace soundmap
