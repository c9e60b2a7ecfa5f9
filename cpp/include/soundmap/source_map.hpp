// The source map: one entry per physical sound, fused over the whole run (beyond the paper's
// Table I, which estimates each stream from its last 2 s). Streams are the paper's evidence that
// bearings belong together; the source map ties the streams of one static sound together across
// time (pauses, stream breaks, separate passes) and estimates its position from all of them.
//
// Causal and incremental: update(t) uses nothing after t, so online == offline.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "soundmap/params.hpp"

namespace soundmap {

/// The source map above the streams: one entry per physical sound over the whole run.
#define SOUNDMAP_SOURCE_MAP_PARAMS(X)                                                            \
  X(double, bearing_sigma_deg, 2.0, "", "deg", 0.0, kInf,                                      \
    "Bearing noise (1 sigma) of one detection: DSBF/MLF error plus the pose's heading error "  \
    "in a reverberant room; gates and the position covariance are in units of it")            \
  X(double, chunk_duration, 1.0, "", "s", 0.0, kInf,                                           \
    "a stream's bearings are tested against the map in chunks of this length: a stream that "  \
    "switches to another sound (a crossing) gives chunks that fit the other sound")           \
  X(int, min_chunk_bearings, 5, "", "", 2.0, kInf,                                             \
    "a chunk with fewer bearings is only added by continuity")                                 \
  X(int, first_chunk_bearings, 8, "", "", 0.0, kInf,                                           \
    "a stream with no source yet closes its first chunk early")                                \
  X(int, chunk_keep, 16, "", "", 2.0, kInf, "bearings kept per chunk (an even subsample)")     \
  X(int, max_chunks, 200, "", "", 4.0, kInf,                                                   \
    "per source; beyond, every other old chunk is dropped")                                    \
  X(double, gate, 3.0, "", "", 0.0, kInf,                                                      \
    "a chunk fits a source when the median of its normalized bearing residuals is below this") \
  X(double, label_weight, 1.0, "", "", -kInf, kInf,                                            \
    "eq. (2)'s label term on the association cost (in gate units): a chunk whose label "       \
    "evidence disagrees with the source's label pays this much")                               \
  X(double, continuity_bonus, 0.5, "", "", -kInf, kInf,                                        \
    "a chunk whose stream's previous chunk joined a source is pulled to it by this much")      \
  X(double, split_gate, 4.0, "", "", 0.0, kInf,                                                \
    "members of a position source whose median normalized residual grows past this split off") \
  X(double, huber, 1.5, "", "", 0.0, kInf,                                                     \
    "Huber loss knee (in sigmas) of the bearing-only least squares")                           \
  X(double, independent_per_chunk, 2.0, "", "", 0.0, kInf,                                     \
    "bearings of one chunk are not independent (reverberation and pose errors are slow): the " \
    "covariance counts this many independent bearings per chunk")                              \
  X(double, merge_chi2, 9.21, "", "", -kInf, kInf,                                             \
    "two position sources merge when the squared Mahalanobis distance under their summed "     \
    "covariances (+ position_floor^2 I) is below this (99 % for 2 dof) and labels don't "      \
    "conflict")                                                                                \
  X(double, position_floor, 0.1, "", "m", 0.0, kInf, "added to merge covariances (model error)") \
  X(double, max_position_std, 1.0, "", "m", 0.0, kInf,                                         \
    "a larger 1-sigma major axis -> direction only")                                           \
  X(double, max_relative_std, 0.25, "", "", 0.0, kInf, "... or larger than this fraction of the range") \
  X(double, min_spread_deg, 5.0, "", "deg", 0.0, kInf, "bearings must span this angle at the source") \
  X(double, max_range, 15.0, "", "m", 0.0, kInf, "from the last vantage point")                \
  X(int, min_observations, 20, "", "", 0.0, kInf,                                              \
    "a source goes on the map once it has this many bearings (0.6 s of a sound detected in "   \
    "every frame; the middle of the flat 15-30 range on the calibration rooms)")               \
  X(double, temperature, 16.0, "", "nats", 0.0, kInf,                                          \
    "label posterior (tools/calibrate_source_labels.py, README 'The source map'): a frame's "  \
    "log-likelihood for model c is -distance_c / temperature")                                 \
  X(double, unknown_margin, 3.0, "", "nats", -kInf, kInf,                                      \
    "the open-set hypothesis ('unknown', a sound unlike every model) has the frame's nearest " \
    "distance plus this: a model wins only by being nearest consistently")                     \
  X(double, excess_cap, 6.0, "", "nats", 0.0, kInf,                                            \
    "a frame's excess over its nearest model counts at most this much: a few garbage frames "  \
    "cannot outvote the rest")                                                                 \
  X(double, vote_nats, 10.0, "", "nats", 0.0, kInf,                                            \
    "a label-only observation (no distances) counts as this many nats for its label")          \
  X(double, min_probability, 0.9, "", "", 0.0, 1.0,                                            \
    "the map label needs this posterior, else 'unknown'")                                      \
  X(bool, reflection_needs_parallax, false, "", "", -kInf, kInf,                                \
    "a direction-only source is taken for a wall reflection only when no point of its ray on "  \
    "the room's side of the wall fits its bearings too; else it stays a direction-only source "  \
    "(soundmap explore sets this: an undecided sound is worth a look, and more vantage points "  \
    "decide it). Off: the image's direction is evidence enough")                                \
  X(bool, concurrent_rays, true, "", "", -kInf, kInf,                                           \
    "two direction-only sources whose labels do not decide it (an intermittent sound whose "    \
    "short streams PCMs leaves unknown) are one sound when a third, heard from a third place, " \
    "passes through their crossing too: two rays always meet, three from distinct places "     \
    "rarely do by chance. Off: a crossing needs the same decided label")                       \
  X(double, concurrent_gate, 1.5, "", "", 0.0, kInf,                                            \
    "concurrent_rays: each of the three sets of bearings fits the crossing with a median "      \
    "normalized residual below this (nominal noise gives 0.67, a 6-bearing median spreads by "  \
    "~0.3; the association gate is looser because a chunk joins a source already supported)")

struct SourceMapParams {
  SOUNDMAP_PARAMS(SourceMapParams, SOUNDMAP_SOURCE_MAP_PARAMS)
};

/// One bearing of a sound: the robot position it was taken from and its map-frame direction.
struct MapBearing {
  double t = 0.0;
  Eigen::Vector2d from = Eigen::Vector2d::Zero();
  double bearing = 0.0;  ///< rad, map frame
};

/// One observation that joined a stream this frame, as the source map sees it.
struct SourceMapInput {
  int stream = -1;
  MapBearing bearing;
  std::string label;             ///< PCMs label of the frame ("unknown" when rejected)
  std::vector<float> distances;  ///< PCMs distance (nats) to every model; may be empty
};

/// One entry of the source map.
using LabelProbabilities = std::vector<std::pair<std::string, double>>;
using TimeSpans = std::vector<std::pair<double, double>>;
#define SOUNDMAP_MAP_SOURCE_FIELDS(X)                                                                                                                                                                 \
  X(int, id, 0, "the entry")                                                                                                                                                                          \
  X(bool, positioned, false, "kind \"position\" (else \"direction\")")                                                                                                                                \
  X(Eigen::Vector2d, position, Eigen::Vector2d::Zero(), "m, map frame")                                                                                                                               \
  X(Eigen::Matrix2d, covariance, Eigen::Matrix2d::Zero(), "m^2")                                                                                                                                      \
  X(double, bearing, 0.0, "rad, map frame (direction kind)")                                                                                                                                          \
  X(Eigen::Vector2d, from, Eigen::Vector2d::Zero(), "vantage point of `bearing`")                                                                                                                     \
  X(std::string, label, "unknown", "the posterior's decision")                                                                                                                                        \
  X(LabelProbabilities, probabilities, {}, "classes + \"unknown\"")                                                                                                                                   \
  X(double, first_seen, 0.0, "s")                                                                                                                                                                     \
  X(double, last_seen, 0.0, "s")                                                                                                                                                                      \
  X(int, observations, 0, "bearings that joined (all, not only those kept)")                                                                                                                          \
  X(double, residual, 0.0, "median |bearing residual| / bearing sigma of the kept bearings at the estimate (a point source with the nominal noise gives 0.67; a set of unrelated bearings far more)") \
  X(std::vector<int>, streams, {}, "stream ids, ascending")                                                                                                                                           \
  X(TimeSpans, spans, {}, "time spans of its member chunks, merged")

struct MapSourceEntry {
  SOUNDMAP_FIELDS(MapSourceEntry, SOUNDMAP_MAP_SOURCE_FIELDS)
};

/// A straight reflector of the room (a wall face), from the occupancy map: the segment a-b and
/// its unit normal pointing into the room (the free side).
struct Wall {
  Eigen::Vector2d a = Eigen::Vector2d::Zero();
  Eigen::Vector2d b = Eigen::Vector2d::Zero();
  Eigen::Vector2d normal = Eigen::Vector2d::UnitY();
};

/// A map source explained as the first-order image of another (positioned, better supported)
/// source in a wall: a reflection, not a sound. Not in sources().
#define SOUNDMAP_MAP_REFLECTION_FIELDS(X)                                                        \
  X(int, id, 0, "the reflection's own entry")                                                  \
  X(int, of, 0, "the real source it mirrors")                                                  \
  X(int, wall, 0, "index into the walls given")                                                \
  X(Eigen::Vector2d, image, Eigen::Vector2d::Zero(), "m, the real source mirrored in the wall") \
  X(double, residual, 0.0, "median normalized bearing residual against the image")             \
  X(int, observations, 0, "bearings that joined")                                              \
  X(double, first_seen, 0.0, "s")                                                              \
  X(double, last_seen, 0.0, "s")                                                               \
  X(std::vector<int>, streams, {}, "stream ids")

struct MapReflection {
  SOUNDMAP_FIELDS(MapReflection, SOUNDMAP_MAP_REFLECTION_FIELDS)
};

/// The label evidence of a set of frames: summed log-likelihoods from PCMs distances (models...,
/// unknown), plus the votes of frames that came with a label only.
struct LabelEvidence {
  Eigen::VectorXd log_likelihood;
  std::map<std::string, int> votes;
  int labelled = 0;  ///< frames with a known label and no distances
  LabelEvidence& operator+=(const LabelEvidence& o);
  LabelEvidence& operator-=(const LabelEvidence& o);
};

/// The incremental source map. Feed it every frame with the observations the tracker accepted.
class SourceMap {
 public:
  /// `labels`: the PCMs model names, in the order of SourceMapInput::distances.
  explicit SourceMap(const SourceMapParams& params = {}, std::vector<std::string> labels = {});
  const SourceMapParams& params() const { return params_; }

  /// One time step. `ended`: streams that ended (or were merged away) this step.
  void update(double t, const std::vector<SourceMapInput>& inputs, const std::vector<int>& ended);
  /// Stream `from` continues as `into` (the tracker merged them).
  void merge_streams(int from, int into);

  /// The room's reflectors (plain data; none: no reflection test). Set before the run.
  void set_walls(std::vector<Wall> walls);
  const std::vector<Wall>& walls() const { return walls_; }

  /// Every source with at least min_observations bearings, by id; reflections left out.
  std::vector<MapSourceEntry> sources() const;
  /// Sources explained as wall reflections of a real one (as of the last update), by id.
  std::vector<MapReflection> reflections() const;
  /// The source a stream's bearings currently go to (-1: none yet).
  int source_of_stream(int stream) const;
  /// The map label of a source (for the per-time-step estimates); "unknown" if none.
  std::string label_of(int source) const;
  /// Sources (all, confirmed or not) alive in memory.
  std::size_t size() const { return sources_.size(); }

 private:
  struct Chunk {
    int stream = -1;
    std::vector<MapBearing> bearings;  ///< all while open; chunk_keep once closed
    int count = 0;                     ///< bearings it had before subsampling
    LabelEvidence evidence;
    double t0 = 0.0, t1 = 0.0;
  };
  struct Source {
    int id = 0;
    std::vector<Chunk> chunks;
    LabelEvidence evidence;
    int observations = 0;
    bool positioned = false;
    Eigen::Vector2d position = Eigen::Vector2d::Zero();
    Eigen::Matrix2d covariance = Eigen::Matrix2d::Zero();
    double bearing = 0.0;
    Eigen::Vector2d from = Eigen::Vector2d::Zero();
    double residual = 0.0;
    double first_seen = 0.0, last_seen = 0.0;
    std::vector<int> streams;
    std::vector<std::pair<double, double>> spans;
  };

  void close_chunk(Chunk&& chunk);
  int associate(const Chunk& chunk, int exclude) const;
  void add_chunk(Source& s, Chunk&& chunk);
  /// Adds the chunk to source `to` (a new source if -1); the chunk's stream continues there.
  int place(Chunk&& chunk, int to);
  void thin(Source& s) const;
  void solve(Source& s) const;
  void split(Source& s);
  void merge_sources();
  bool merge_one();  ///< the first mergeable pair, merged; false when there is none
  bool fits_position(const Source& s, const std::vector<MapBearing>& b, double& stat) const;
  bool fits_joint(const Source& s, const std::vector<MapBearing>& b, double& stat) const;
  /// Two direction-only sources that cross: a third direction-only source from a distinct
  /// place (every pair of vantage points >= min_spread_deg apart at the crossing) fits it too.
  /// `la`, `lb`: their decided labels (the caller has them).
  bool crossing_confirmed(const Source& a, const Source& b, const std::string& la,
                          const std::string& lb) const;
  std::string decided_label(const LabelEvidence& evidence) const;
  /// Posterior over the models (+ any label seen only in votes) and "unknown" (last).
  std::vector<std::pair<std::string, double>> posterior(const LabelEvidence& evidence) const;
  void add_frame(LabelEvidence& evidence, const SourceMapInput& in) const;
  static std::vector<MapBearing> all_bearings(const Source& s);  ///< every kept bearing
  /// The reflection test of every confirmed source (after the map changed).
  void find_reflections();
  /// labels: the decided label of every source with min_observations or more, by id.
  bool reflection_of(const Source& s, const std::map<int, std::string>& labels,
                     MapReflection& out) const;
  int resolve(int stream) const;  ///< the stream a merged-away stream continues as
  void close_open(int stream);    ///< closes the stream's open chunk, if it has one
  Source* find(int id);
  const Source* find(int id) const;

  SourceMapParams params_;
  std::vector<std::string> labels_;
  std::map<std::string, int> label_index_;
  std::vector<Source> sources_;
  std::map<int, Chunk> open_;           ///< the open chunk of every live stream
  std::map<int, int> stream_source_;    ///< stream -> source of its last closed chunk
  std::map<int, int> stream_alias_;     ///< merged-away stream -> the one it continues as
  std::vector<int> changed_;            ///< sources that took or lost chunks this step
  std::vector<Wall> walls_;
  std::map<int, MapReflection> reflections_;  ///< source id -> why it is a reflection
  int next_id_ = 0;
  double t_ = 0.0;
};

/// Bearing-only position of a set of rays: robust (Huber) Gauss-Newton from `start`; the
/// covariance counts `independent` bearings per `per_chunk` bearings. Returns false when the
/// geometry does not fix a position (parallel rays, behind the rays, singular).
bool fit_position(const std::vector<MapBearing>& b, double sigma, double huber,
                  double max_range, Eigen::Vector2d& position, Eigen::Matrix2d& covariance,
                  double correlation = 1.0);

}  // namespace soundmap
