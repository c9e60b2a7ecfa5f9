// The labelled sound map (paper IV-C, Table I): streams -> per-stream triangulation every step,
// with the reliability of each position and an optional fusion of a stream's estimates; the
// source map (source_map.hpp) above the streams.
#pragma once

#include <Eigen/Core>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "soundmap/params.hpp"
#include "soundmap/source_map.hpp"
#include "soundmap/tracking.hpp"
#include "soundmap/triangulation.hpp"

namespace soundmap {

/// Fusion of a stream's estimates from disjoint windows (static source) and merging of
/// same-label streams; config section [triangulation].
#define SOUNDMAP_FUSION_PARAMS(X)                                                                \
  X(bool, enabled, true, "fuse", "", -kInf, kInf,                                              \
    "fuse a stream's estimates from disjoint windows (static source)")                         \
  X(double, interval, 2.0, "fusion_interval", "s", 0.0, kInf,                                  \
    "between fused estimates; = the triangulation window, so fused windows do not overlap "   \
    "and their errors are independent (fusing overlapping windows would be overconfident)")    \
  X(double, merge_chi2, 9.21, "", "", -kInf, kInf,                                             \
    "two live streams with the same known label whose positions agree this well (squared "    \
    "Mahalanobis distance under the summed covariances; 9.21 = 99 % for 2 dof) are one sound " \
    "split by a mis-association: the younger is merged into the older; <= 0 disables")        \
  X(double, merge_radius, 0.5, "", "m", -kInf, kInf,                                           \
    "... or whose positions are closer than this (a split stream's estimate is biased by the " \
    "other sound's observations it took)")                                                     \
  X(double, consensus_chi2, 9.21, "", "", -kInf, kInf,                                         \
    "fusion keeps the largest set of a stream's window estimates that agree (chi2 under the "  \
    "summed covariances) and drops the rest: windows that mixed in another sound's bearings "  \
    "give confident wrong positions; <= 0 fuses all")                                          \
  X(int, max_windows, 32, "fusion_max_windows", "", 2.0, kInf,                                 \
    "window estimates kept per stream for that consensus (its cost is their square each "     \
    "step): past this the older half is thinned to every other one")

struct FusionParams {
  SOUNDMAP_PARAMS(FusionParams, SOUNDMAP_FUSION_PARAMS)
};

/// Table I-3, the label the map reports for a stream: the majority of its identified frames,
/// but only when the evidence is more than a guess. One or two stray frames of a wrong model in a
/// stream that PCMs otherwise rejects (a sound unlike any model) would label it with full
/// confidence; a close vote between two models is a coin toss. Either reads "unknown".
/// (The stream's own label for eq. 2-3 stays the plain majority: tracking wants any hint.)
/// Config section [triangulation].
#define SOUNDMAP_LABEL_VOTE_PARAMS(X)                                                            \
  X(int, min_votes, 2, "label_min_votes", "", 1.0, kInf,                                       \
    "the map label is the stream's majority label only when it has this many identified "     \
    "frames (1 = plain majority) ...")                                                         \
  X(double, min_ratio, 1.5, "label_vote_ratio", "", 1.0, kInf,                                 \
    "... and this many times the runner-up's votes (1 = a tie loses), else 'unknown'; chosen " \
    "on rooms of training clips, not on the demo (README 'Map labels')")

struct LabelVoteParams {
  SOUNDMAP_PARAMS(LabelVoteParams, SOUNDMAP_LABEL_VOTE_PARAMS)
};

/// The map label of `votes` under `params` ("unknown" votes are ignored).
std::string vote_label(const std::map<std::string, int>& votes, const LabelVoteParams& params);

/// One sound on the map at one time step.
using LabelVotes = std::map<std::string, int>;
#define SOUNDMAP_MAPPED_SOURCE_FIELDS(X)                                                       \
  X(int, id, 0, "the stream")                                                                  \
  X(std::string, label, {}, "vote_label of the votes (Table I-3)")                             \
  X(LabelVotes, votes, {}, "identified frames per label")                                      \
  X(SourceEstimate, estimate, {}, "position + covariance, or direction + reason")              \
  X(Eigen::Vector2d, origin, Eigen::Vector2d::Zero(), "robot position of the newest sample")   \
  X(double, first_seen, 0.0, "s")                                                              \
  X(double, last_seen, 0.0, "s")                                                               \
  X(int, observations, 0, "samples of the stream")                                             \
  X(bool, has_fused, false, "fused position over disjoint windows (static source)")            \
  X(Eigen::Vector2d, fused_position, Eigen::Vector2d::Zero(), "m, map frame")                  \
  X(Eigen::Matrix2d, fused_covariance, Eigen::Matrix2d::Zero(), "m^2")                         \
  X(int, fused_count, 0, "window estimates fused")                                             \
  X(int, source_id, -1, "the source-map entry this stream belongs to (-1: none yet)")          \
  X(std::string, map_label, {}, "that source's label (all its evidence), else `label`")

struct MappedSource {
  SOUNDMAP_FIELDS(MappedSource, SOUNDMAP_MAPPED_SOURCE_FIELDS)
};

/// Table I at every time step for every live stream. Ended streams leave the live map and are
/// kept (with their last estimate) in the history.
class SoundMap {
 public:
  SoundMap(const TrackingParams& tracking = {}, const TriangulationParams& triangulation = {},
           const FusionParams& fusion = {}, const LabelVoteParams& labels = {},
           const SourceMapParams& source_map = {}, std::vector<std::string> models = {});

  /// One time step: join observations to streams, then estimate every live stream.
  /// Returns the stream id of every observation (input order).
  std::vector<int> update(double t, const Pose2D& pose, const std::vector<Observation>& obs);

  /// Live sources with at least min_observations samples, by id.
  const std::vector<MappedSource>& sources() const { return sources_; }
  /// Ended sources (min_observations or more), in the order they ended.
  const std::vector<MappedSource>& history() const { return history_; }
  const StreamTracker& tracker() const { return tracker_; }
  double time() const { return t_; }
  /// One entry per physical sound over the whole run (above the streams).
  const SourceMap& source_map() const { return source_map_; }
  /// The room's reflectors for the source map's reflection test (SourceMap::set_walls).
  void set_walls(std::vector<Wall> walls) { source_map_.set_walls(std::move(walls)); }
  /// (from, into) of every merge so far: stream `from` continues as `into`.
  const std::vector<std::pair<int, int>>& merges() const { return merges_; }

 private:
  void estimate_stream(const SoundStream& s, MappedSource& out);
  void merge_duplicates();

  StreamTracker tracker_;
  RansacTriangulator triangulator_;
  FusionParams fusion_;
  LabelVoteParams labels_;
  SourceMap source_map_;
  std::vector<SourceMapInput> map_inputs_;
  std::map<int, MappedSource> state_;  ///< latest MappedSource of every live stream
  std::map<int, double> last_fused_t_;
  /// Disjoint-window estimates (position, covariance) of every live stream, for the fusion.
  std::map<int, std::vector<std::pair<Eigen::Vector2d, Eigen::Matrix2d>>> fusion_samples_;
  std::vector<MappedSource> sources_;
  std::vector<MappedSource> history_;
  std::vector<std::pair<int, int>> merges_;
  double t_ = 0.0;
  // Scratch buffers reused across steps (no per-step allocation of the window arrays).
  Eigen::VectorXd x_, y_, phi_;
};

}  // namespace soundmap
