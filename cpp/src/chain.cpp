#include "soundmap/chain.hpp"

#include <cmath>
#include <cstring>
#include <stdexcept>
#include <utility>

#include "soundmap/constants.hpp"

namespace soundmap {

namespace {

const std::string kUnknown = "unknown";

std::vector<std::string> model_names(const PcmsModelSet& models) {
  std::vector<std::string> out;
  for (const PitchClusterMap& m : models.models()) out.push_back(m.label);
  return out;
}

/// estimates.csv's row of a live stream (soundmap.results.EstimateRow).
ChainEstimate estimate_row(const MappedSource& s) {
  ChainEstimate e;
  e.stream_id = s.id;
  // The label of the sound this stream belongs to, from all the map's evidence so far.
  e.label = s.source_id >= 0 ? s.map_label : s.label;
  e.source_id = s.source_id;
  e.position = s.estimate.kind == EstimateKind::Position;
  if (e.position) {
    // The map's position: the fusion of the stream's consistent window estimates when there
    // is one, else the current window's.
    const Eigen::Vector2d& p = s.has_fused ? s.fused_position : s.estimate.position;
    e.x = p.x();
    e.y = p.y();
  } else {
    e.x = s.origin.x();  // robot position of the stream's newest observation
    e.y = s.origin.y();
    if (s.estimate.kind == EstimateKind::Direction) e.bearing = s.estimate.bearing;
  }
  return e;
}

}  // namespace

AuditionChain::AuditionChain(const ArrayGeometry& geometry, const ChainParams& params,
                             PcmsModelSet models)
    : geometry_(geometry),
      params_(params),
      models_(std::move(models)),
      names_(model_names(models_)),
      frontend_(std::make_unique<FrontEnd>(geometry_, params_.frontend)),
      map_(params_.tracking, params_.triangulation, params_.fusion, params_.labels,
           params_.source_map, names_) {
  const StftParams& s = params_.frontend.stft;
  hop_ = s.hop_length;
  length_ = s.frame_length;
  rate_ = s.sample_rate;
  if (hop_ < 1 || hop_ > length_) {
    throw std::invalid_argument("the hop must be 1..frame_length samples");
  }
  if (models_.binarizer().bins() != length_ / 2 + 1) {
    throw std::invalid_argument("the PCMs models were made for " +
                                std::to_string(models_.binarizer().params().frame_length) +
                                "-sample frames, the front-end makes " +
                                std::to_string(length_) + "-sample ones");
  }
  buffer_.setZero(geometry_.size(), length_);
  for (int i = 0; i < geometry_.size(); ++i) keep_.push_back(i);
}

double AuditionChain::next_time() const {
  if (filled_ + hop_ < length_) return std::numeric_limits<double>::quiet_NaN();
  // Frame i covers samples [hop i, hop i + n): its centre is the time stamp.
  return (static_cast<double>(hop_) * frames_ + length_ / 2.0) / rate_;
}

void AuditionChain::exclude(const std::vector<int>& mics) {
  std::vector<int> keep;
  for (int i = 0; i < geometry_.size(); ++i) {
    bool out = false;
    for (const int m : mics) out = out || m == i;
    if (!out) keep.push_back(i);
  }
  if (keep == keep_) return;
  if (keep.size() < 3) throw std::invalid_argument("fewer than 3 mics left");
  Eigen::Matrix3Xd pos(3, static_cast<Eigen::Index>(keep.size()));
  for (size_t k = 0; k < keep.size(); ++k) {
    pos.col(static_cast<Eigen::Index>(k)) = geometry_.mics().col(keep[k]);
  }
  frontend_ = std::make_unique<FrontEnd>(
      keep.size() == static_cast<size_t>(geometry_.size()) ? geometry_
                                                           : ArrayGeometry(geometry_.name(), pos),
      params_.frontend);
  keep_ = std::move(keep);
}

std::optional<ChainFrame> AuditionChain::push(const Eigen::Ref<const RowMatrixXf>& hop,
                                              const Pose2D& pose, bool trusted) {
  if (hop.rows() != geometry_.size() || hop.cols() != hop_) {
    throw std::invalid_argument("push expects " + std::to_string(geometry_.size()) + " x " +
                                std::to_string(hop_) + " samples, got " +
                                std::to_string(hop.rows()) + " x " + std::to_string(hop.cols()));
  }
  if (!hop.allFinite()) throw std::invalid_argument("audio hop contains NaN or Inf");
  const double t = next_time();
  for (Eigen::Index m = 0; m < buffer_.rows(); ++m) {
    float* row = buffer_.row(m).data();
    std::memmove(row, row + hop_, sizeof(float) * static_cast<size_t>(length_ - hop_));
    buffer_.row(m).tail(hop_) = hop.row(m);
  }
  filled_ = std::min(filled_ + hop_, length_);
  if (std::isnan(t)) return std::nullopt;
  if (!(std::isfinite(pose.x) && std::isfinite(pose.y) && std::isfinite(pose.theta))) {
    throw std::invalid_argument("mapping: the pose must be three finite numbers (x, y, theta)");
  }
  ++frames_;

  ChainFrame out;
  out.t = t;
  // Averaged spectra (frontend.spectrum_frames > 1) are kept in world directions.
  if (std::isfinite(last_theta_)) frontend_->turned(pose.theta - last_theta_);
  last_theta_ = pose.theta;
  FrameResult fr;
  if (keep_.size() == static_cast<size_t>(geometry_.size())) {
    fr = frontend_->process_rows(buffer_, t);
  } else {
    subset_.resize(static_cast<Eigen::Index>(keep_.size()), length_);
    for (size_t k = 0; k < keep_.size(); ++k) {
      subset_.row(static_cast<Eigen::Index>(k)) = buffer_.row(keep_[k]);
    }
    fr = frontend_->process_rows(subset_, t);
  }
  out.detections = std::move(fr.detections);
  out.spectrum = std::move(fr.spectrum);
  const size_t n = out.detections.size();
  obs_.clear();
  if (n > 0) {
    const SpectrumRows mags = fr.separated.cwiseAbs();
    // Every model's distance too: the source map's label evidence (all frames, not only those
    // that passed the frame decision).
    out.identifications = models_.identify_with_distances(mags, out.distances);
    for (size_t k = 0; k < n; ++k) {
      const int model = out.identifications[k].model;
      out.labels.push_back(model >= 0 ? names_[static_cast<size_t>(model)] : kUnknown);
    }
    // A pose that is lost or ambiguous would put the bearings anywhere: the detections are
    // reported (stream -1) but join no stream and no triangulation.
    if (trusted) {
      const Eigen::Index models = out.distances.cols();
      for (size_t k = 0; k < n; ++k) {
        const Eigen::Index i = static_cast<Eigen::Index>(k);
        std::vector<float> d(static_cast<size_t>(models));
        for (Eigen::Index c = 0; c < models; ++c) d[static_cast<size_t>(c)] = out.distances(i, c);
        obs_.push_back({out.detections[k].azimuth_deg * (kPi / 180.0), out.labels[k],
                        out.detections[k].power, std::move(d)});
      }
    }
  }
  out.stream_ids = map_.update(t, pose, obs_);
  out.stream_ids.resize(n, -1);  // untrusted: no stream
  for (const MappedSource& s : map_.sources()) out.estimates.push_back(estimate_row(s));
  return out;
}

}  // namespace soundmap
