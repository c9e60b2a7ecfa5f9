#include "soundmap/source_map.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iterator>
#include <limits>
#include <stdexcept>

#include "soundmap/constants.hpp"
#include "soundmap/triangulation.hpp"  // wrap_angle

namespace soundmap {

namespace {

constexpr double kMinSourceRange = 0.3;  // m from the latest vantage point: closer is a ghost

bool is_unknown(const std::string& label) { return label.empty() || label == "unknown"; }

double median(std::vector<double>& v) {
  if (v.empty()) return std::numeric_limits<double>::infinity();
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid), v.end());
  return v[mid];
}

// Normalized residuals of bearings against a position with covariance `cov`: the bearing noise
// plus the position's own uncertainty across the line of sight.
double median_residual(const std::vector<MapBearing>& b, const Eigen::Vector2d& p,
                       const Eigen::Matrix2d& cov, double sigma, double max_range) {
  std::vector<double> r;
  r.reserve(b.size());
  for (const MapBearing& q : b) {
    const Eigen::Vector2d d = p - q.from;
    const double rho = d.norm();
    if (rho < 1e-3 || rho > max_range) {
      r.push_back(std::numeric_limits<double>::infinity());
      continue;
    }
    const Eigen::Vector2d across(-d.y() / rho, d.x() / rho);
    const double s2 = sigma * sigma + across.dot(cov * across) / (rho * rho);
    r.push_back(std::abs(wrap_angle(q.bearing - std::atan2(d.y(), d.x()))) / std::sqrt(s2));
  }
  return median(r);
}

// The point where the rays meet in the least-squares sense (distance to the lines); false when
// the rays are (nearly) parallel.
bool intersect_rays(const std::vector<MapBearing>& b, Eigen::Vector2d& p) {
  Eigen::Matrix2d a = Eigen::Matrix2d::Zero();
  Eigen::Vector2d c = Eigen::Vector2d::Zero();
  for (const MapBearing& q : b) {
    const Eigen::Vector2d n(-std::sin(q.bearing), std::cos(q.bearing));
    const Eigen::Matrix2d nn = n * n.transpose();
    a += nn;
    c += nn * q.from;
  }
  const double tr = a.trace();
  if (tr <= 0.0 || a.determinant() < 1e-4 * tr * tr) return false;
  p = a.ldlt().solve(c);
  return p.allFinite();
}

// Chunk spans closer than this (s) are one span: a sound with short pauses is heard once.
constexpr double kSpanGap = 1.5;

// True when two sources were heard at a common time (a span of one overlaps one of the other).
bool heard_together(const TimeSpans& u, const TimeSpans& v) {
  for (const auto& [u0, u1] : u) {
    for (const auto& [v0, v1] : v) {
      if (u0 <= v1 && v0 <= u1) return true;
    }
  }
  return false;
}

// Sorts the spans and joins those within kSpanGap of each other.
void merge_spans(std::vector<std::pair<double, double>>& spans) {
  std::sort(spans.begin(), spans.end());
  std::vector<std::pair<double, double>> out;
  for (const auto& sp : spans) {
    if (!out.empty() && sp.first <= out.back().second + kSpanGap) {
      out.back().second = std::max(out.back().second, sp.second);
    } else {
      out.push_back(sp);
    }
  }
  spans = std::move(out);
}

double circular_mean(const std::vector<MapBearing>& b) {
  double s = 0.0, c = 0.0;
  for (const MapBearing& q : b) {
    s += std::sin(q.bearing);
    c += std::cos(q.bearing);
  }
  return std::atan2(s, c);
}

}  // namespace

bool fit_position(const std::vector<MapBearing>& b, double sigma, double huber, double max_range,
                  Eigen::Vector2d& position, Eigen::Matrix2d& covariance, double correlation) {
  if (b.size() < 3) return false;
  Eigen::Vector2d p = position;
  if (!p.allFinite() && !intersect_rays(b, p)) return false;
  Eigen::Matrix2d h = Eigen::Matrix2d::Zero();
  double wsum = 0.0, wr2 = 0.0;
  for (int iter = 0; iter < 12; ++iter) {
    h.setZero();
    Eigen::Vector2d g = Eigen::Vector2d::Zero();
    wsum = wr2 = 0.0;
    for (const MapBearing& q : b) {
      const double dx = p.x() - q.from.x(), dy = p.y() - q.from.y();
      const double r2 = dx * dx + dy * dy;
      if (r2 < 1e-6) return false;
      const Eigen::Vector2d jac(-dy / r2, dx / r2);  // d atan2(dy, dx) / d p
      const double res = wrap_angle(q.bearing - std::atan2(dy, dx));
      const double a = std::abs(res) / sigma;
      const double w = a <= huber ? 1.0 : huber / a;  // IRLS weight of the Huber loss
      h.noalias() += w * jac * jac.transpose();
      g.noalias() += w * jac * res;
      wsum += w;
      wr2 += w * res * res;
    }
    const double tr = h.trace();
    if (tr <= 0.0 || h.determinant() <= 1e-10 * tr * tr) return false;
    const Eigen::Vector2d step = h.ldlt().solve(g);
    p += step;
    if (!p.allFinite() || step.norm() > 2.0 * max_range) return false;
    if (step.norm() < 1e-4) break;
  }
  // In front of the rays: a position behind most of them is a mirror solution.
  int front = 0;
  for (const MapBearing& q : b) {
    front += (p - q.from).dot(Eigen::Vector2d(std::cos(q.bearing), std::sin(q.bearing))) > 0.0;
  }
  if (front < 0.8 * static_cast<double>(b.size())) return false;
  // Residual scale above the nominal noise inflates the covariance (model error).
  const double scale = std::max(1.0, wsum > 0.0 ? wr2 / wsum / (sigma * sigma) : 1.0);
  covariance = h.inverse() * sigma * sigma * scale * correlation;
  position = p;
  return covariance.allFinite();
}

SourceMap::SourceMap(const SourceMapParams& params, std::vector<std::string> labels)
    : params_(params), labels_(std::move(labels)) {
  if (!(params_.bearing_sigma_deg > 0.0)) throw std::invalid_argument("bearing_sigma_deg must be > 0");
  if (!(params_.chunk_duration > 0.0)) throw std::invalid_argument("chunk_duration must be > 0");
  if (params_.min_chunk_bearings < 2) throw std::invalid_argument("min_chunk_bearings must be >= 2");
  if (params_.chunk_keep < 2) throw std::invalid_argument("chunk_keep must be >= 2");
  if (params_.max_chunks < 4) throw std::invalid_argument("max_chunks must be >= 4");
  if (!(params_.gate > 0.0)) throw std::invalid_argument("gate must be > 0");
  if (!(params_.concurrent_gate > 0.0)) throw std::invalid_argument("concurrent_gate must be > 0");
  if (!(params_.temperature > 0.0)) throw std::invalid_argument("temperature must be > 0");
  if (!(params_.independent_per_chunk > 0.0)) {
    throw std::invalid_argument("independent_per_chunk must be > 0");
  }
  if (!(params_.min_probability >= 0.0 && params_.min_probability <= 1.0)) {
    throw std::invalid_argument("min_probability must be in [0, 1]");
  }
  for (size_t k = 0; k < labels_.size(); ++k) label_index_[labels_[k]] = static_cast<int>(k);
}

LabelEvidence& LabelEvidence::operator+=(const LabelEvidence& o) {
  if (log_likelihood.size() == 0) log_likelihood = Eigen::VectorXd::Zero(o.log_likelihood.size());
  if (o.log_likelihood.size() == log_likelihood.size()) log_likelihood += o.log_likelihood;
  for (const auto& [label, n] : o.votes) votes[label] += n;
  labelled += o.labelled;
  return *this;
}

LabelEvidence& LabelEvidence::operator-=(const LabelEvidence& o) {
  if (o.log_likelihood.size() == log_likelihood.size()) log_likelihood -= o.log_likelihood;
  for (const auto& [label, n] : o.votes) votes[label] -= n;
  labelled -= o.labelled;
  return *this;
}

void SourceMap::add_frame(LabelEvidence& e, const SourceMapInput& in) const {
  const Eigen::Index n = static_cast<Eigen::Index>(labels_.size());
  if (static_cast<Eigen::Index>(in.distances.size()) == n && n > 0) {
    // Calibrated log-likelihoods: -(distance - nearest distance, capped) / T for each model;
    // the open-set hypothesis ("a sound unlike every model") pays unknown_margin.
    if (e.log_likelihood.size() != n + 1) e.log_likelihood = Eigen::VectorXd::Zero(n + 1);
    const double temp = params_.temperature;
    double nearest = std::numeric_limits<double>::infinity();
    for (Eigen::Index c = 0; c < n; ++c) {
      const double d = in.distances[static_cast<size_t>(c)];
      if (std::isfinite(d)) nearest = std::min(nearest, d);
    }
    if (!std::isfinite(nearest)) return;
    for (Eigen::Index c = 0; c < n; ++c) {
      const double d = in.distances[static_cast<size_t>(c)];
      e.log_likelihood[c] -= std::min(std::isfinite(d) ? d - nearest : 1e3, params_.excess_cap) / temp;
    }
    e.log_likelihood[n] -= std::min(params_.unknown_margin, params_.excess_cap) / temp;
    return;
  }
  if (is_unknown(in.label)) return;  // a bare "unknown": no evidence either way
  ++e.votes[in.label];
  ++e.labelled;
}

std::vector<std::pair<std::string, double>> SourceMap::posterior(const LabelEvidence& e) const {
  // Classes: the models, then labels known only from votes; "unknown" last. A bare vote counts
  // vote_nats for its label (the others pay it), and half of that against "unknown".
  std::vector<std::pair<std::string, double>> out;
  const double v = params_.vote_nats / params_.temperature;
  const bool has_ll = e.log_likelihood.size() == static_cast<Eigen::Index>(labels_.size()) + 1;
  for (size_t k = 0; k < labels_.size(); ++k) {
    const auto it = e.votes.find(labels_[k]);
    const int n = it == e.votes.end() ? 0 : it->second;
    out.emplace_back(labels_[k], (has_ll ? e.log_likelihood[static_cast<Eigen::Index>(k)] : 0.0) -
                                     v * (e.labelled - n));
  }
  for (const auto& [label, n] : e.votes) {
    if (n > 0 && label_index_.count(label) == 0) {
      out.emplace_back(label, -v * (e.labelled - n));
    }
  }
  out.emplace_back("unknown",
                   (has_ll ? e.log_likelihood[static_cast<Eigen::Index>(labels_.size())] : 0.0) -
                       0.5 * v * e.labelled);
  double top = -std::numeric_limits<double>::infinity();
  for (const auto& [label, x] : out) top = std::max(top, x);
  double sum = 0.0;
  for (auto& [label, x] : out) sum += (x = std::exp(x - top));
  for (auto& [label, x] : out) x /= sum;
  return out;
}

std::string SourceMap::decided_label(const LabelEvidence& e) const {
  const bool has_ll = e.log_likelihood.size() > 0 && e.log_likelihood.cwiseAbs().maxCoeff() > 0.0;
  if (!has_ll && e.labelled == 0) return "unknown";
  const auto p = posterior(e);
  const auto best = std::max_element(p.begin(), p.end(), [](const auto& a, const auto& b) {
    return a.second < b.second;
  });
  return best->second < params_.min_probability ? std::string("unknown") : best->first;
}

std::vector<MapBearing> SourceMap::all_bearings(const Source& s) {
  std::vector<MapBearing> all;
  for (const Chunk& c : s.chunks) all.insert(all.end(), c.bearings.begin(), c.bearings.end());
  return all;
}

int SourceMap::resolve(int stream) const {
  for (auto it = stream_alias_.find(stream); it != stream_alias_.end();
       it = stream_alias_.find(stream)) {
    stream = it->second;
  }
  return stream;
}

void SourceMap::close_open(int stream) {
  auto it = open_.find(stream);
  if (it == open_.end()) return;
  Chunk c = std::move(it->second);
  open_.erase(it);
  if (!c.bearings.empty()) close_chunk(std::move(c));
}

SourceMap::Source* SourceMap::find(int id) {
  for (Source& s : sources_) {
    if (s.id == id) return &s;
  }
  return nullptr;
}

const SourceMap::Source* SourceMap::find(int id) const {
  for (const Source& s : sources_) {
    if (s.id == id) return &s;
  }
  return nullptr;
}

bool SourceMap::fits_position(const Source& s, const std::vector<MapBearing>& b,
                              double& stat) const {
  stat = median_residual(b, s.position, s.covariance, params_.bearing_sigma_deg * kDeg,
                         params_.max_range);
  return stat <= params_.gate;
}

// A direction-only source and new bearings fit when together they fix a position that fits
// both, or, when the joint rays stay parallel, when the new ones point the same way from about
// the same place.
bool SourceMap::fits_joint(const Source& s, const std::vector<MapBearing>& b,
                           double& stat) const {
  const double sigma = params_.bearing_sigma_deg * kDeg;
  std::vector<MapBearing> all = all_bearings(s);
  const size_t own = all.size();
  all.insert(all.end(), b.begin(), b.end());
  Eigen::Vector2d p = Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Matrix2d cov;
  if (fit_position(all, sigma, params_.huber, params_.max_range, p, cov)) {
    const std::vector<MapBearing> mine(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(own));
    const double own_stat = median_residual(mine, p, Eigen::Matrix2d::Zero(), sigma, 1e9);
    stat = median_residual(b, p, Eigen::Matrix2d::Zero(), sigma, params_.max_range);
    return own_stat <= params_.gate && stat <= params_.gate;
  }
  // Parallel: the new bearings must point the same way from about the same place, i.e. fit a
  // far point on the source's ray.
  const Eigen::Vector2d far =
      s.from + params_.max_range * Eigen::Vector2d(std::cos(s.bearing), std::sin(s.bearing));
  stat = median_residual(b, far, Eigen::Matrix2d::Zero(), sigma, 1e9);
  return stat <= params_.gate;
}

bool SourceMap::crossing_confirmed(const Source& a, const Source& b, const std::string& la,
                                   const std::string& lb) const {
  // One sound is one stream at a time: pieces of it heard at overlapping times would be two
  // sounds (several sounds play at once; an intermittent one comes back after its pauses).
  if (heard_together(a.spans, b.spans)) return false;
  const double sigma = params_.bearing_sigma_deg * kDeg;
  const std::vector<MapBearing> ba = all_bearings(a), bb = all_bearings(b);
  std::vector<MapBearing> ab = ba;
  ab.insert(ab.end(), bb.begin(), bb.end());
  Eigen::Vector2d p = Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Matrix2d cov;
  if (!fit_position(ab, sigma, params_.huber, params_.max_range, p, cov)) return false;
  const Eigen::Matrix2d zero = Eigen::Matrix2d::Zero();
  const double g = params_.concurrent_gate;
  if (median_residual(ba, p, zero, sigma, params_.max_range) > g ||
      median_residual(bb, p, zero, sigma, params_.max_range) > g) {
    return false;
  }
  // Distinct places: the rays from any two of them cross at p at >= min_spread (and not
  // nearly head-on, where two rays are one line and fix nothing along it).
  const double min_sin = std::sin(params_.min_spread_deg * kDeg);
  const auto apart = [&](const Eigen::Vector2d& u, const Eigen::Vector2d& v) {
    const Eigen::Vector2d du = (u - p).normalized(), dv = (v - p).normalized();
    return std::abs(du.x() * dv.y() - du.y() * dv.x()) >= min_sin;
  };
  if (!apart(a.from, b.from)) return false;
  for (const Source& c : sources_) {
    if (c.id == a.id || c.id == b.id || c.positioned) continue;
    const std::string lc = decided_label(c.evidence);
    if (!is_unknown(lc) && ((!is_unknown(la) && la != lc) || (!is_unknown(lb) && lb != lc))) {
      continue;
    }
    if (!apart(a.from, c.from) || !apart(b.from, c.from) || heard_together(a.spans, c.spans) ||
        heard_together(b.spans, c.spans)) {
      continue;
    }
    if (median_residual(all_bearings(c), p, zero, sigma, params_.max_range) <= g) {
      return true;
    }
  }
  return false;
}

int SourceMap::associate(const Chunk& chunk, int exclude) const {
  auto prev_it = stream_source_.find(chunk.stream);
  const int prev = prev_it == stream_source_.end() ? -1 : prev_it->second;
  const std::string chunk_label = decided_label(chunk.evidence);
  int best = -1;
  double best_cost = std::numeric_limits<double>::infinity();
  for (const Source& s : sources_) {
    if (s.id == exclude) continue;
    const std::string label = decided_label(s.evidence);
    const bool known = !is_unknown(label) && !is_unknown(chunk_label);
    double stat = 0.0;
    if (s.positioned) {
      if (!fits_position(s, chunk.bearings, stat)) continue;
    } else {
      if (!fits_joint(s, chunk.bearings, stat)) continue;
      // Rays in other directions always meet somewhere (Fig. 2's point P), even rays from the
      // same vantage point (two sounds heard from one place cross there): across streams that
      // is only evidence with the same label. Rays that point the source's way make no new
      // crossing; fits_joint has checked that they agree with its ray.
      const bool same_way = std::abs(wrap_angle(circular_mean(chunk.bearings) - s.bearing)) <
                            params_.gate * params_.bearing_sigma_deg * kDeg;
      if (s.id != prev && !same_way && !(known && label == chunk_label)) continue;
    }
    // eq. (2) in spirit: the fit, a label term, and the stream's continuity.
    const double agree = known ? (label == chunk_label ? 1.0 : 0.0) : 0.5;
    const double cost = stat + params_.label_weight * (1.0 - agree) -
                        (s.id == prev ? params_.continuity_bonus : 0.0);
    if (cost < best_cost) {
      best_cost = cost;
      best = s.id;
    }
  }
  return best;
}

void SourceMap::solve(Source& s) const {
  const double sigma = params_.bearing_sigma_deg * kDeg;
  const std::vector<MapBearing> all = all_bearings(s);
  const Chunk& last = s.chunks.back();
  s.bearing = circular_mean(last.bearings);
  Eigen::Vector2d from = Eigen::Vector2d::Zero();
  for (const MapBearing& q : last.bearings) from += q.from;
  s.from = from / static_cast<double>(last.bearings.size());
  const double per_chunk = static_cast<double>(all.size()) / static_cast<double>(s.chunks.size());
  const double correlation = std::max(1.0, per_chunk / params_.independent_per_chunk);
  Eigen::Vector2d p = s.positioned
                          ? s.position
                          : Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Matrix2d cov;
  bool ok = fit_position(all, sigma, params_.huber, params_.max_range, p, cov, correlation);
  if (!ok && s.positioned) {  // the warm start may be stale after a split: start afresh
    p = Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
    ok = fit_position(all, sigma, params_.huber, params_.max_range, p, cov, correlation);
  }
  if (ok) {
    const double range = (p - s.from).norm();
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(cov);
    const double major = std::sqrt(std::max(eig.eigenvalues()[1], 0.0));
    // Angle the vantage points subtend at the source (Table I-2's "nearly parallel" test).
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    const Eigen::Vector2d ref = s.from - p;
    const double a0 = std::atan2(ref.y(), ref.x());
    for (const MapBearing& q : all) {
      const Eigen::Vector2d d = q.from - p;
      const double a = wrap_angle(std::atan2(d.y(), d.x()) - a0);
      lo = std::min(lo, a);
      hi = std::max(hi, a);
    }
    // Not beside the latest vantage point: bearings taken while driving straight at a sound
    // are near parallel, and some noise draws fit a point next to the last vantage points,
    // where the near rays' 1/r Jacobian makes the covariance tiny (a ghost at the robot). No
    // sound is that close to the array's centre (the robot keeps its clearance from things).
    ok = range >= kMinSourceRange && range <= params_.max_range &&
         major <= params_.max_position_std &&
         major <= params_.max_relative_std * std::max(range, 0.5) &&
         hi - lo >= params_.min_spread_deg * kDeg;
  }
  s.positioned = ok;
  if (ok) {
    s.position = p;
    s.covariance = cov;
    s.residual = median_residual(all, p, Eigen::Matrix2d::Zero(), sigma, 1e9);
  } else {
    // Direction only: the spread of the latest chunk's bearings about their mean.
    std::vector<double> r;
    for (const MapBearing& q : last.bearings) {
      r.push_back(std::abs(wrap_angle(q.bearing - s.bearing)) / sigma);
    }
    s.residual = median(r);
  }
}

void SourceMap::thin(Source& s) const {
  // Drop every other chunk of the older half: the evidence sums stay, the geometry keeps its
  // spread in time and space.
  while (static_cast<int>(s.chunks.size()) > params_.max_chunks) {
    const size_t half = s.chunks.size() / 2;
    std::vector<Chunk> kept;
    kept.reserve(s.chunks.size());
    for (size_t k = 0; k < s.chunks.size(); ++k) {
      if (k >= half || k % 2 == 0) kept.push_back(std::move(s.chunks[k]));
    }
    s.chunks = std::move(kept);
  }
}

void SourceMap::add_chunk(Source& s, Chunk&& chunk) {
  // Keep an even subsample of the chunk's bearings (memory and cost per source are bounded).
  const int keep = params_.chunk_keep;
  if (static_cast<int>(chunk.bearings.size()) > keep) {
    std::vector<MapBearing> sub;
    sub.reserve(static_cast<size_t>(keep));
    const double step = static_cast<double>(chunk.bearings.size() - 1) / (keep - 1);
    for (int k = 0; k < keep; ++k) {
      sub.push_back(chunk.bearings[static_cast<size_t>(std::lround(k * step))]);
    }
    chunk.bearings = std::move(sub);
  }
  s.evidence += chunk.evidence;
  s.observations += chunk.count;
  if (s.chunks.empty()) s.first_seen = chunk.t0;
  s.first_seen = std::min(s.first_seen, chunk.t0);
  s.last_seen = std::max(s.last_seen, chunk.t1);
  if (!std::binary_search(s.streams.begin(), s.streams.end(), chunk.stream)) {
    s.streams.insert(std::upper_bound(s.streams.begin(), s.streams.end(), chunk.stream),
                     chunk.stream);
  }
  s.spans.emplace_back(chunk.t0, chunk.t1);
  merge_spans(s.spans);
  s.chunks.push_back(std::move(chunk));
  thin(s);
  changed_.push_back(s.id);
  solve(s);
}

void SourceMap::split(Source& s) {
  if (!s.positioned || s.chunks.size() < 3) return;
  const double sigma = params_.bearing_sigma_deg * kDeg;
  std::vector<Chunk> out;
  std::vector<Chunk> kept;
  for (Chunk& c : s.chunks) {
    const double stat = median_residual(c.bearings, s.position, s.covariance, sigma, 1e9);
    (stat > params_.split_gate ? out : kept).push_back(std::move(c));
  }
  s.chunks = std::move(kept);
  if (out.empty()) return;
  if (s.chunks.empty()) {  // nothing fits any more: keep the majority as it was
    s.chunks = std::move(out);
    return;
  }
  for (const Chunk& c : out) {
    s.evidence -= c.evidence;
    s.observations -= c.count;
  }
  solve(s);
  changed_.push_back(s.id);
  const int sid = s.id;
  for (Chunk& c : out) {
    // The chunk's stream no longer continues here.
    auto it = stream_source_.find(c.stream);
    if (it != stream_source_.end() && it->second == sid) stream_source_.erase(it);
    const int to = associate(c, sid);
    place(std::move(c), to);
  }
}

int SourceMap::place(Chunk&& chunk, int to) {
  Source* dst = to >= 0 ? find(to) : nullptr;
  if (dst == nullptr) {
    sources_.push_back(Source{});
    sources_.back().id = next_id_++;
    dst = &sources_.back();
  }
  const int id = dst->id;
  const int stream = chunk.stream;
  add_chunk(*dst, std::move(chunk));
  stream_source_[stream] = id;
  return id;
}

void SourceMap::close_chunk(Chunk&& chunk) {
  auto prev_it = stream_source_.find(chunk.stream);
  const int prev = prev_it == stream_source_.end() ? -1 : prev_it->second;
  int to = -1;
  if (static_cast<int>(chunk.bearings.size()) < params_.min_chunk_bearings) {
    if (prev < 0) return;  // too little to place and nothing to continue: noise
    to = prev;             // the paper's tracking already says these belong together
  } else {
    to = associate(chunk, -1);
  }
  const int id = place(std::move(chunk), to);
  if (Source* s = find(id)) split(*s);
}

void SourceMap::merge_sources() {
  // One merge at a time, then the pairs again (the list changed). Each merge removes a source;
  // a split inside one may add sources back, so the passes are bounded as well: a long run with
  // many sounds must not recurse without end (it overflowed the stack as recursion).
  const size_t limit = 4 * sources_.size() + 16;
  for (size_t pass = 0; pass < limit; ++pass) {
    if (!merge_one()) return;
  }
}

bool SourceMap::merge_one() {
  const double floor2 = params_.position_floor * params_.position_floor;
  for (size_t i = 0; i < sources_.size(); ++i) {
    for (size_t j = i + 1; j < sources_.size(); ++j) {
      Source& a = sources_[i];
      Source& b = sources_[j];
      const auto changed = [&](int id) {
        return std::find(changed_.begin(), changed_.end(), id) != changed_.end();
      };
      if (!changed(a.id) && !changed(b.id)) continue;  // an unchanged pair was checked before
      const std::string la = decided_label(a.evidence), lb = decided_label(b.evidence);
      const bool conflict = !is_unknown(la) && !is_unknown(lb) && la != lb;
      if (conflict) continue;
      bool same = false;
      if (a.positioned && b.positioned) {
        const Eigen::Vector2d d = a.position - b.position;
        const Eigen::Matrix2d c =
            a.covariance + b.covariance + floor2 * Eigen::Matrix2d::Identity();
        same = d.dot(c.ldlt().solve(d)) < params_.merge_chi2;
        const Source& big = a.observations >= b.observations ? a : b;
        const Source& small = a.observations >= b.observations ? b : a;
        // Heard at different times (no common span) close to the other: the same static sound
        // heard again, one estimate biased by what it was mixed with (another sound in nearly
        // the same direction on an earlier pass).
        const bool near_again = !heard_together(a.spans, b.spans) && d.norm() < 1.0;
        if (!same && (small.chunks.size() <= 4 || near_again)) {
          // ... or a young source's bearings fit the larger one's position: its own estimate
          // was pulled off by the wrong bearings it took (outliers, another sound's frames).
          // (Only young ones: testing every pair's bearings costs O(sources x bearings).)
          double stat = 0.0;
          same = fits_position(big, all_bearings(small), stat);
        }
      } else if (a.positioned != b.positioned) {
        const Source& p = a.positioned ? a : b;
        const Source& q = a.positioned ? b : a;
        double stat = 0.0;
        same = fits_position(p, all_bearings(q), stat);
      } else {
        double stat = 0.0;
        // As in associate(): two rays meet somewhere unless they point the same way, so a
        // crossing of two direction-only sources needs the same label.
        const bool agree = !is_unknown(la) && la == lb;
        const bool same_way =
            std::abs(wrap_angle(a.bearing - b.bearing)) < params_.gate * params_.bearing_sigma_deg * kDeg;
        same = (same_way || agree) && fits_joint(a, all_bearings(b), stat);
        // Undecided labels (la, lb may be unknown but do not conflict): a third ray confirms.
        if (!same && !same_way && params_.concurrent_rays) same = crossing_confirmed(a, b, la, lb);
      }
      if (!same) continue;
      // Merge into the older source.
      size_t ki = a.first_seen <= b.first_seen ? i : j;
      const size_t gi = ki == i ? j : i;
      Source gone = std::move(sources_[gi]);
      sources_.erase(sources_.begin() + static_cast<std::ptrdiff_t>(gi));
      if (gi < ki) --ki;
      Source& into = sources_[ki];
      // Re-point the streams of the absorbed source.
      for (auto& [stream, src] : stream_source_) {
        if (src == gone.id) src = into.id;
      }
      const bool was_positioned = into.positioned;
      // The sums include chunks the absorbed source had thinned away.
      into.evidence += gone.evidence;
      into.observations += gone.observations;
      for (Chunk& c : gone.chunks) into.chunks.push_back(std::move(c));
      std::sort(into.chunks.begin(), into.chunks.end(),
                [](const Chunk& x, const Chunk& y) { return x.t0 < y.t0; });
      thin(into);
      std::vector<int> streams;
      std::set_union(into.streams.begin(), into.streams.end(), gone.streams.begin(),
                     gone.streams.end(), std::back_inserter(streams));
      into.streams = std::move(streams);
      into.spans.insert(into.spans.end(), gone.spans.begin(), gone.spans.end());
      merge_spans(into.spans);
      into.first_seen = std::min(into.first_seen, gone.first_seen);
      into.last_seen = std::max(into.last_seen, gone.last_seen);
      if (!was_positioned && gone.positioned) {
        into.position = gone.position;
        into.positioned = true;
      }
      solve(into);
      changed_.push_back(into.id);
      split(into);
      return true;  // the list changed: merge_sources() starts over (few changed pairs)
    }
  }
  return false;
}

void SourceMap::update(double t, const std::vector<SourceMapInput>& inputs,
                       const std::vector<int>& ended) {
  if (t < t_) throw std::invalid_argument("source map: time went backwards");
  t_ = t;
  for (const SourceMapInput& in : inputs) {
    if (in.stream < 0) continue;
    const int stream = resolve(in.stream);
    auto [it, fresh] = open_.try_emplace(stream);
    Chunk& c = it->second;
    if (fresh || c.bearings.empty()) {
      c.stream = stream;
      c.t0 = in.bearing.t;
      c.evidence = LabelEvidence{};
    }
    c.bearings.push_back(in.bearing);
    add_frame(c.evidence, in);
    ++c.count;
    c.t1 = in.bearing.t;
  }
  for (int id : ended) close_open(id);
  std::vector<int> ready;
  for (const auto& [id, c] : open_) {
    const int n = static_cast<int>(c.bearings.size());
    const bool placed = stream_source_.count(id) > 0;
    if ((c.t1 - c.t0 >= params_.chunk_duration - 1e-9 && n >= params_.min_chunk_bearings) ||
        (!placed && n >= params_.first_chunk_bearings)) {
      ready.push_back(id);
    }
  }
  for (int id : ready) close_open(id);
  const bool dirty = !changed_.empty();
  if (dirty) merge_sources();
  changed_.clear();
  // Forget sources that never reached the map and have been silent for a long time.
  sources_.erase(std::remove_if(sources_.begin(), sources_.end(),
                                [&](const Source& s) {
                                  return s.observations < params_.min_observations &&
                                         s.last_seen < t - 30.0;
                                }),
                 sources_.end());
  if (dirty) find_reflections();
}

void SourceMap::set_walls(std::vector<Wall> walls) {
  for (Wall& w : walls) {
    const double len = (w.b - w.a).norm(), nn = w.normal.norm();
    if (!(len > 0.0) || !(nn > 0.0) || !w.a.allFinite() || !w.b.allFinite() ||
        !w.normal.allFinite()) {
      throw std::invalid_argument("a wall needs two distinct finite end points and a normal");
    }
    w.normal /= nn;
  }
  walls_ = std::move(walls);
  find_reflections();
}

// A source is a reflection when its bearings are explained by the first-order image of a
// positioned, better supported source in a wall: the median normalized residual of its
// bearings against the image (the image covariance mirrored) within the association gate, the
// candidate direction-only or positioned beyond that wall, the real source in front of it, the
// reflection point (where the path from the vantage point to the image meets the wall) on the
// wall's segment for most of its bearings, most of its chunks heard while the real source was
// (a reflection exists only while its source sounds), and no label conflict. The gates are the
// bearing-noise model's.
bool SourceMap::reflection_of(const Source& s, const std::map<int, std::string>& labels,
                              MapReflection& out) const {
  if (walls_.empty() || s.observations < params_.min_observations) return false;
  if (s.positioned) {  // only a position beyond a wall can be an image
    bool beyond = false;
    for (const Wall& w : walls_) beyond |= (s.position - w.a).dot(w.normal) < 0.0;
    if (!beyond) return false;
  }
  const double sigma = params_.bearing_sigma_deg * kDeg;
  const std::vector<MapBearing> b = all_bearings(s);
  if (b.empty()) return false;
  const std::string& label = labels.at(s.id);
  double best = std::numeric_limits<double>::infinity();
  for (const Source& r : sources_) {
    if (r.id == s.id || !r.positioned || r.observations < params_.min_observations ||
        r.observations <= s.observations) {
      continue;
    }
    // A reflection sounds like its source (labels must not conflict) and is heard only while
    // the source is: most of the candidate's chunks overlap the real source's spans.
    const std::string& rl = labels.at(r.id);
    if (!is_unknown(label) && !is_unknown(rl) && label != rl) continue;
    // r.spans are sorted and disjoint (merge_spans), so their ends are sorted too: the first
    // span ending at or after the chunk's start is the only one that can overlap it first.
    size_t during = 0;
    for (const Chunk& c : s.chunks) {
      const auto it = std::lower_bound(
          r.spans.begin(), r.spans.end(), c.t0,
          [](const std::pair<double, double>& sp, double t0) { return sp.second < t0; });
      during += it != r.spans.end() && it->first <= c.t1;
    }
    if (2 * during <= s.chunks.size()) continue;
    for (size_t w = 0; w < walls_.size(); ++w) {
      const Wall& wall = walls_[w];
      const Eigen::Vector2d& n = wall.normal;
      const double dr = (r.position - wall.a).dot(n);
      if (dr <= 0.0) continue;  // the real source must be on the room's side
      if (s.positioned && (s.position - wall.a).dot(n) >= 0.0) continue;  // inside: a sound
      const Eigen::Vector2d image = r.position - 2.0 * dr * n;
      // The reflection point on the wall's segment for most bearings: tested first, as it is
      // cheap and fails for most (source, wall) pairs of a room with many short walls. Stops
      // as soon as the majority is decided either way.
      const Eigen::Vector2d ab = wall.b - wall.a;
      size_t on = 0, seen = 0;
      for (const MapBearing& q : b) {
        if (2 * on > b.size() || 2 * (on + b.size() - seen) <= b.size()) break;
        ++seen;
        const double df = (q.from - wall.a).dot(n);
        if (df <= 0.0) continue;  // heard from behind the wall
        const Eigen::Vector2d hit = q.from + df / (df + dr) * (image - q.from);
        const double u = (hit - wall.a).dot(ab) / ab.squaredNorm();
        on += u >= 0.0 && u <= 1.0;
      }
      if (2 * on <= b.size()) continue;
      const Eigen::Matrix2d m = Eigen::Matrix2d::Identity() - 2.0 * n * n.transpose();
      const Eigen::Matrix2d cov = m * r.covariance * m.transpose();
      const double stat = median_residual(b, image, cov, sigma, 1e9);
      if (!(stat <= params_.gate) || stat >= best) continue;
      best = stat;
      out.id = s.id;
      out.of = r.id;
      out.wall = static_cast<int>(w);
      out.image = image;
      out.residual = stat;
      out.observations = s.observations;
      out.first_seen = s.first_seen;
      out.last_seen = s.last_seen;
      out.streams = s.streams;
    }
  }
  if (!std::isfinite(best)) return false;
  if (!s.positioned && params_.reflection_needs_parallax) {
    // A direction-only sound fits its image only as far as its bearings can tell: when a point
    // on its ray, on the room's side of the wall, fits them too, they cannot tell a reflection
    // from a sound standing in the room, and it stays on the map as a direction-only source (to
    // be investigated). Without this, such a sound in an image's direction is taken for the
    // reflection and vanishes from the map (randroom-4's female voice, 1.5 m from a wall, heard
    // for 3.6 s from one place: the explorer never went to look).
    const Wall& wall = walls_[static_cast<size_t>(out.wall)];
    const Eigen::Vector2d dir(std::cos(s.bearing), std::sin(s.bearing));
    const Eigen::Matrix2d floor =
        params_.position_floor * params_.position_floor * Eigen::Matrix2d::Identity();
    for (double range = 0.5; range <= params_.max_range; range += 0.25) {
      const Eigen::Vector2d q = s.from + range * dir;
      if ((q - wall.a).dot(wall.normal) <= 0.0) break;  // at the wall
      if (median_residual(b, q, floor, sigma, 1e9) <= params_.gate) return false;
    }
  }
  return true;
}

void SourceMap::find_reflections() {
  reflections_.clear();
  if (walls_.empty()) return;
  // Each source's decided label once (not once per pair: the posterior is not free).
  std::map<int, std::string> labels;
  for (const Source& s : sources_) {
    if (s.observations >= params_.min_observations) labels[s.id] = decided_label(s.evidence);
  }
  for (const Source& s : sources_) {
    MapReflection r;
    if (reflection_of(s, labels, r)) reflections_[s.id] = std::move(r);
  }
}

std::vector<MapReflection> SourceMap::reflections() const {
  std::vector<MapReflection> out;
  for (const auto& [id, r] : reflections_) {
    if (find(id) != nullptr) out.push_back(r);
  }
  return out;
}

void SourceMap::merge_streams(int from, int into) {
  if (from == into) return;
  stream_alias_[from] = into;
  close_open(from);
  if (stream_source_.count(into) == 0) {
    auto f = stream_source_.find(from);
    if (f != stream_source_.end()) stream_source_[into] = f->second;
  }
}

int SourceMap::source_of_stream(int stream) const {
  stream = resolve(stream);
  auto it = stream_source_.find(stream);
  if (it != stream_source_.end()) {
    const Source* s = find(it->second);
    // A reflection is no sound: its streams' estimates point at no map source.
    return s != nullptr && s->observations >= params_.min_observations &&
                   reflections_.count(s->id) == 0
               ? s->id
               : -1;
  }
  // A young stream (no chunk closed yet): the positioned source its bearings fit so far, if
  // exactly one does. This only labels its estimates; the association waits for the chunk.
  auto open = open_.find(stream);
  if (open == open_.end() || open->second.bearings.size() < 3) return -1;
  int found = -1;
  for (const Source& s : sources_) {
    if (!s.positioned || s.observations < params_.min_observations) continue;
    if (reflections_.count(s.id) > 0) continue;
    double stat = 0.0;
    if (!fits_position(s, open->second.bearings, stat)) continue;
    if (found >= 0) return -1;  // ambiguous
    found = s.id;
  }
  return found;
}

std::string SourceMap::label_of(int source) const {
  const Source* s = find(source);
  return s != nullptr ? decided_label(s->evidence) : std::string("unknown");
}

std::vector<MapSourceEntry> SourceMap::sources() const {
  std::vector<MapSourceEntry> out;
  for (const Source& s : sources_) {
    if (s.observations < params_.min_observations) continue;
    if (reflections_.count(s.id) > 0) continue;  // reflections()
    MapSourceEntry e;
    e.id = s.id;
    e.positioned = s.positioned;
    e.position = s.position;
    e.covariance = s.covariance;
    e.bearing = s.bearing;
    e.from = s.from;
    e.label = decided_label(s.evidence);
    e.probabilities = posterior(s.evidence);
    e.first_seen = s.first_seen;
    e.last_seen = s.last_seen;
    e.observations = s.observations;
    e.residual = s.residual;
    e.streams = s.streams;
    e.spans = s.spans;
    out.push_back(std::move(e));
  }
  std::sort(out.begin(), out.end(),
            [](const MapSourceEntry& a, const MapSourceEntry& b) { return a.id < b.id; });
  return out;
}

}  // namespace soundmap
