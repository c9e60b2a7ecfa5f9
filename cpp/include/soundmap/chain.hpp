// The audition chain of paper Fig. 1, hop by hop, in one object: the frame buffer, the array
// front-end (STFT -> spatial spectrum -> MLF -> FBS), PCMs identification of every separated
// spectrum (III-B), and the sound map (streams eq. 2-3, RANSAC triangulation Table I, the source
// map). One push per hop returns everything the frame produced as plain data, so the Python
// pipeline crosses the binding once per hop and the C++ example runs the very same code.
//
// What stays outside: where the array is (the pose provider: a poses file, the MRPT filter, a
// bag's /tf) and which mics are healthy (soundmap.health): the caller passes the frame's pose
// and whether it is trusted, and tells the chain which mics to leave out.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "soundmap/array.hpp"
#include "soundmap/frontend.hpp"
#include "soundmap/params.hpp"
#include "soundmap/pcms.hpp"
#include "soundmap/sound_map.hpp"

namespace soundmap {

/// Every stage's parameters, as the config sections hold them: [frontend] is FrontEndParams,
/// [tracking] TrackingParams, [triangulation] TriangulationParams + FusionParams +
/// LabelVoteParams, [source_map] SourceMapParams. PCMs' binarizer and decision come with the
/// models ([pcms] reaches them when the models are loaded).
#define SOUNDMAP_CHAIN_PARAMS(X)                                                                 \
  X(FrontEndParams, frontend, {}, "", "", -kInf, kInf, "front-end (DSBF, MLF, FBS)")           \
  X(TrackingParams, tracking, {}, "", "", -kInf, kInf, "sound streams (eq. 2-3)")              \
  X(TriangulationParams, triangulation, {}, "", "", -kInf, kInf, "RANSAC triangulation (Table I)") \
  X(FusionParams, fusion, {}, "", "", -kInf, kInf, "fusion of a stream's window estimates")    \
  X(LabelVoteParams, labels, {}, "", "", -kInf, kInf, "a stream's map label (Table I-3)")      \
  X(SourceMapParams, source_map, {}, "", "", -kInf, kInf, "the source map")

struct ChainParams {
  SOUNDMAP_PARAMS(ChainParams, SOUNDMAP_CHAIN_PARAMS)
};

/// One row of estimates.csv: a live stream's estimate at the frame's time.
#define SOUNDMAP_CHAIN_ESTIMATE_FIELDS(X)                                                        \
  X(int, stream_id, 0, "the stream")                                                           \
  X(std::string, label, "",                                                                    \
    "the stream's source-map label when it has a source (all its evidence), else its vote")    \
  X(bool, position, false, "a position (else a direction)")                                    \
  X(double, x, 0.0,                                                                            \
    "m, map frame: the position (fused over disjoint windows when there is one), or the "      \
    "robot position the direction is seen from")                                              \
  X(double, y, 0.0, "m, map frame")                                                            \
  X(double, bearing, std::numeric_limits<double>::quiet_NaN(),                                 \
    "rad, map frame, of a direction; NaN for a position")                                      \
  X(int, source_id, -1, "the stream's source-map entry (-1: none yet)")

struct ChainEstimate {
  SOUNDMAP_FIELDS(ChainEstimate, SOUNDMAP_CHAIN_ESTIMATE_FIELDS)
};

/// Everything one frame produced; detection k's label, identification, distances and stream
/// are entry (row) k.
#define SOUNDMAP_CHAIN_FRAME_FIELDS(X)                                                           \
  X(double, t, 0.0, "frame centre (s)")                                                        \
  X(std::vector<Detection>, detections, {}, "MLF's detections, strongest first")               \
  X(std::vector<std::string>, labels, {}, "PCMs label of each detection, or \"unknown\"")      \
  X(std::vector<Identification>, identifications, {}, "PCMs decision of each detection")       \
  X(Eigen::MatrixXf, distances, {},                                                            \
    "detections x models (nats): the source map's label evidence")                             \
  X(std::vector<int>, stream_ids, {},                                                          \
    "the stream each detection joined; -1: none (a duplicate in a gate, or an untrusted pose)") \
  X(std::vector<ChainEstimate>, estimates, {}, "every live stream after this frame, by id")    \
  X(SpatialSpectrum, spectrum, {}, "the frame's spatial spectrum")

struct ChainFrame {
  SOUNDMAP_FIELDS(ChainFrame, SOUNDMAP_CHAIN_FRAME_FIELDS)
};

class AuditionChain {
 public:
  /// Throws std::invalid_argument when the parameters do not fit together (from the stages).
  AuditionChain(const ArrayGeometry& geometry, const ChainParams& params, PcmsModelSet models);

  /// The time stamp of the frame the next hop completes; NaN while that hop only fills the
  /// frame buffer (the first frame_length / hop - 1 hops).
  double next_time() const;
  /// One hop (mics x hop_length, row-major as numpy's). Returns the frame it completes, mapped
  /// from `pose` (the pose at next_time(); unused while filling); an untrusted pose keeps the
  /// detections out of the streams. Throws std::invalid_argument on a hop of the wrong shape
  /// or with NaN / Inf (the buffer is then left as it was).
  std::optional<ChainFrame> push(const Eigen::Ref<const RowMatrixXf>& hop, const Pose2D& pose = {},
                                 bool trusted = true);

  /// The frame of the last push that completed one (all mics): what channel health watches.
  const RowMatrixXf& frame() const { return buffer_; }
  /// Leave these mics out from the next frame on (the front-end is rebuilt for the others:
  /// DSBF steering, MLF's main-lobe model); empty = use every mic.
  void exclude(const std::vector<int>& mics);
  /// The mics the front-end uses (indices into the geometry).
  const std::vector<int>& mics() const { return keep_; }

  /// The sound map now: live streams, ended ones, the source map.
  const SoundMap& map() const { return map_; }
  /// The room's reflectors for the source map's reflection test (SourceMap::set_walls).
  void set_walls(std::vector<Wall> walls) { map_.set_walls(std::move(walls)); }
  const PcmsModelSet& models() const { return models_; }
  const std::vector<std::string>& model_labels() const { return names_; }
  const ChainParams& params() const { return params_; }
  const ArrayGeometry& geometry() const { return geometry_; }
  int frames() const { return frames_; }

 private:
  ArrayGeometry geometry_;
  ChainParams params_;
  PcmsModelSet models_;
  std::vector<std::string> names_;
  std::unique_ptr<FrontEnd> frontend_;  ///< rebuilt when mics are left out (holds references)
  SoundMap map_;
  std::vector<int> keep_;
  RowMatrixXf buffer_, subset_;
  int hop_ = 0, length_ = 0, filled_ = 0, frames_ = 0;
  double rate_ = 0.0;
  double last_theta_ = std::numeric_limits<double>::quiet_NaN();  ///< previous frame's heading
  std::vector<Observation> obs_;  ///< scratch, reused per frame
};

}  // namespace soundmap
