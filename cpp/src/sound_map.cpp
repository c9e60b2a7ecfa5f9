#include "soundmap/sound_map.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <optional>
#include <stdexcept>

namespace soundmap {

std::string vote_label(const std::map<std::string, int>& votes, const LabelVoteParams& params) {
  std::string best = "unknown";
  int first = 0, second = 0;
  for (const auto& [label, count] : votes) {
    if (label.empty() || label == "unknown") continue;
    if (count > first) {
      second = first;
      first = count;
      best = label;
    } else if (count > second) {
      second = count;
    }
  }
  if (first < std::max(params.min_votes, 1) || first < params.min_ratio * second) return "unknown";
  return best;
}

SoundMap::SoundMap(const TrackingParams& tracking, const TriangulationParams& triangulation,
                   const FusionParams& fusion, const LabelVoteParams& labels,
                   const SourceMapParams& source_map, std::vector<std::string> models)
    : tracker_(tracking),
      triangulator_(triangulation),
      fusion_(fusion),
      labels_(labels),
      source_map_(source_map, std::move(models)) {
  if (labels.min_votes < 1) throw std::invalid_argument("label min_votes must be >= 1");
  if (!(labels.min_ratio >= 1.0)) throw std::invalid_argument("label min_ratio must be >= 1");
}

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
  out.label = vote_label(s.votes, labels_);
  out.votes = s.votes;
  out.first_seen = s.first_seen;
  out.last_seen = s.last_seen;
  out.observations = s.observations;
  out.origin = Eigen::Vector2d(s.samples.back().pose.x, s.samples.back().pose.y);
  // The previous step's RANSAC point is one more start of this step's search (the windows
  // overlap by all but one frame), which lets the search converge in a step or two.
  std::optional<Eigen::Vector2d> warm;
  if (out.estimate.inlier_cross_points > 0) warm = out.estimate.cross_point_mean;
  out.estimate =
      triangulator_.estimate(x_, y_, phi_, static_cast<std::uint64_t>(s.id) + 1, warm);
  const SourceEstimate& e = out.estimate;
  // The position feeds the next frame's direction prediction (tracking with robot motion).
  tracker_.set_position_hint(s.id, e.kind == EstimateKind::Position
                                       ? std::optional<Eigen::Vector2d>(e.position)
                                       : std::nullopt);
  if (!fusion_.enabled || e.kind != EstimateKind::Position) return;
  auto& samples = fusion_samples_[s.id];
  auto it = last_fused_t_.find(s.id);
  if (it == last_fused_t_.end() || t_ - it->second >= fusion_.interval - 1e-9) {
    last_fused_t_[s.id] = t_;
    samples.emplace_back(e.position, e.covariance);
    if (fusion_.max_windows > 1 && static_cast<int>(samples.size()) > fusion_.max_windows) {
      // Thin the older half to every other window: bounded cost, the spread in time stays.
      const size_t half = samples.size() / 2;
      size_t w = 0;
      for (size_t k = 0; k < samples.size(); ++k)
        if (k >= half || k % 2 == 0) samples[w++] = samples[k];
      samples.resize(w);
    }
  }
  // Candidates: the stored disjoint-window estimates plus the current one (the newest data).
  const size_t nc = samples.size() + 1;
  auto cand = [&](size_t k) -> std::pair<Eigen::Vector2d, Eigen::Matrix2d> {
    return k + 1 < nc ? samples[k] : std::make_pair(e.position, e.covariance);
  };
  // Consensus: the member whose chi2 gate holds the most candidates (ties: the later one).
  std::vector<char> best(nc, 1), members(nc, 0);
  if (fusion_.consensus_chi2 > 0.0) {
    size_t best_count = 0;
    for (size_t k = 0; k < nc; ++k) {
      const auto [pk, ck] = cand(k);
      size_t count = 0;
      for (size_t j = 0; j < nc; ++j) {
        const auto [pj, cj] = cand(j);
        const Eigen::Vector2d d = pj - pk;
        members[j] = d.dot((cj + ck).ldlt().solve(d)) < fusion_.consensus_chi2;
        count += members[j];
      }
      if (count >= best_count) {
        best_count = count;
        best = members;
      }
    }
  }
  // Information-form fusion of the consensus set (estimates of one static source).
  Eigen::Matrix2d info = Eigen::Matrix2d::Zero();
  Eigen::Vector2d vec = Eigen::Vector2d::Zero();
  int used = 0;
  for (size_t k = 0; k < nc; ++k) {
    if (!best[k]) continue;
    const auto [pk, ck] = cand(k);
    const Eigen::Matrix2d ik = ck.inverse();
    info += ik;
    vec += ik * pk;
    ++used;
  }
  out.fused_covariance = info.inverse();
  out.fused_position = out.fused_covariance * vec;
  out.has_fused = true;
  out.fused_count = used;
}

void SoundMap::merge_duplicates() {
  if (fusion_.merge_chi2 <= 0.0) return;
  const auto& live = tracker_.live();
  for (size_t i = 0; i < live.size(); ++i) {
    for (size_t j = i + 1; j < live.size(); ++j) {
      auto a = state_.find(live[i].id), b = state_.find(live[j].id);
      if (a == state_.end() || b == state_.end()) continue;
      const SourceEstimate& ea = a->second.estimate;
      const SourceEstimate& eb = b->second.estimate;
      if (ea.kind != EstimateKind::Position || eb.kind != EstimateKind::Position) continue;
      const std::string la = live[i].label(), lb = live[j].label();
      if (la != lb || la == "unknown") continue;
      const Eigen::Vector2d d = ea.position - eb.position;
      const Eigen::Matrix2d c = ea.covariance + eb.covariance;
      if (d.norm() >= fusion_.merge_radius && d.dot(c.ldlt().solve(d)) >= fusion_.merge_chi2) {
        continue;
      }
      const bool i_older = live[i].first_seen <= live[j].first_seen;
      const int into = i_older ? live[i].id : live[j].id;
      const int from = i_older ? live[j].id : live[i].id;
      merges_.emplace_back(from, into);
      MappedSource& keep = state_[into];
      const MappedSource& gone = state_[from];
      if (!keep.has_fused && gone.has_fused) {
        keep.has_fused = true;
        keep.fused_position = gone.fused_position;
        keep.fused_covariance = gone.fused_covariance;
        keep.fused_count = gone.fused_count;
      }
      auto& into_samples = fusion_samples_[into];
      for (const auto& q : fusion_samples_[from]) into_samples.push_back(q);
      fusion_samples_.erase(from);
      state_.erase(from);
      last_fused_t_.erase(from);
      tracker_.merge(into, from);
      state_[into].observations = 0;  // force a fresh estimate from the merged samples
      merge_duplicates();             // the live list changed: start over (few streams)
      return;
    }
  }
}

std::vector<int> SoundMap::update(double t, const Pose2D& pose,
                                  const std::vector<Observation>& obs) {
  t_ = t;
  std::vector<int> ids = tracker_.update(t, pose, obs);
  const int min_obs = tracker_.params().min_observations;
  std::vector<int> ended = tracker_.just_ended();
  for (int id : tracker_.just_ended()) {
    auto it = state_.find(id);
    if (it != state_.end()) {
      if (it->second.observations >= min_obs) history_.push_back(std::move(it->second));
      state_.erase(it);
    }
    last_fused_t_.erase(id);
    fusion_samples_.erase(id);
  }
  const size_t merges_before = merges_.size();
  merge_duplicates();
  // The source map takes every accepted observation with the pose it was made from.
  for (size_t k = merges_before; k < merges_.size(); ++k) {
    source_map_.merge_streams(merges_[k].first, merges_[k].second);
  }
  map_inputs_.clear();
  for (size_t m = 0; m < obs.size(); ++m) {
    if (ids[m] < 0) continue;
    SourceMapInput in;
    in.stream = ids[m];
    in.bearing.t = t;
    in.bearing.from = Eigen::Vector2d(pose.x, pose.y);
    in.bearing.bearing = wrap_angle(pose.theta + obs[m].azimuth);
    in.label = obs[m].label;
    in.distances = obs[m].distances;
    map_inputs_.push_back(std::move(in));
  }
  source_map_.update(t, map_inputs_, ended);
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
    out.source_id = source_map_.source_of_stream(s.id);
    out.map_label = out.source_id >= 0 ? source_map_.label_of(out.source_id) : out.label;
    if (out.observations >= min_obs) sources_.push_back(out);
  }
  std::sort(sources_.begin(), sources_.end(),
            [](const MappedSource& a, const MappedSource& b) { return a.id < b.id; });
  return ids;
}

}  // namespace soundmap
