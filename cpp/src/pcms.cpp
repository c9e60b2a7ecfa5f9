// Pitch-Cluster-Maps identification (paper III-B); the rules are documented in pcms.hpp.
#include "soundmap/pcms.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <sstream>
#include <stdexcept>

#include "soundmap/constants.hpp"

namespace soundmap {

namespace {

/// Shortest form of x, as in Python's messages ("-40", "-37.5").
std::string short_number(double x) {
  std::ostringstream o;
  o << x;
  return o.str();
}
}  // namespace

SpectrumBinarizer::SpectrumBinarizer(const BinarizerParams& params) : params_(params) {
  const double df = static_cast<double>(params_.sample_rate) / params_.frame_length;
  if (params_.f_min <= 0 || params_.f_max <= params_.f_min ||
      params_.f_max > params_.sample_rate / 2.0)
    throw std::invalid_argument("PCMs band must satisfy 0 < f_min < f_max <= fs/2");
  if (params_.bands < 2) throw std::invalid_argument("PCMs binarizer needs at least 2 bands");
  std::sort(params_.levels_db.begin(), params_.levels_db.end());  // thermometer order
  if (params_.levels_db.empty() && !params_.slope_plane && params_.pitch_levels.empty())
    throw std::invalid_argument("PCMs binarizer has no bit plane enabled");
  if (params_.peak_reference && !params_.levels_db.empty() && params_.levels_db.back() >= 0.0)
    throw std::invalid_argument(
        "with peak_reference the levels_db must all be below 0 dB (no band is above the "
        "strongest one, so those bits would never be set)");
  // Mel-spaced triangle corners; a triangle narrower than two bins would miss the FFT grid.
  auto mel = [](double f) { return 2595.0 * std::log10(1.0 + f / 700.0); };
  auto imel = [](double m) { return 700.0 * (std::pow(10.0, m / 2595.0) - 1.0); };
  n_bands_ = params_.bands;
  std::vector<double> pts(n_bands_ + 2);
  for (int i = 0; i < n_bands_ + 2; ++i)
    pts[i] = imel(mel(params_.f_min) + (mel(params_.f_max) - mel(params_.f_min)) * i / (n_bands_ + 1));
  if (pts[2] - pts[0] < 2 * df)
    throw std::invalid_argument("PCMs bands too narrow for the FFT resolution: fewer bands or a "
                                "higher f_min");
  centres_.assign(pts.begin() + 1, pts.end() - 1);
  const int nb = bins();
  first_bin_ = static_cast<int>(std::ceil(pts.front() / df));
  last_bin_ = std::min(nb, static_cast<int>(std::floor(pts.back() / df)) + 1);
  for (auto& v : bin_band_) v.assign(nb, -1);
  for (auto& v : bin_weight_) v.assign(nb, 0.0f);
  for (int k = first_bin_; k < last_bin_; ++k) {
    const double f = k * df;
    int slot = 0;
    for (int b = 0; b < n_bands_ && slot < 2; ++b) {
      const double lo = pts[b], c = pts[b + 1], hi = pts[b + 2];
      const double w = f <= lo || f >= hi ? 0.0 : (f < c ? (f - lo) / (c - lo) : (hi - f) / (hi - c));
      if (w > 0) {
        bin_band_[slot][k] = b;
        bin_weight_[slot][k] = static_cast<float>(w);
        ++slot;
      }
    }
  }
  band_weight_.assign(n_bands_, 0.0f);
  for (int k = first_bin_; k < last_bin_; ++k)
    for (int sl = 0; sl < 2; ++sl)
      if (bin_band_[sl][k] >= 0) band_weight_[bin_band_[sl][k]] += bin_weight_[sl][k];
  for (int k = first_bin_; k < last_bin_; ++k)
    if (bin_band_[0][k] < 0) {  // a bin on a corner: give it a zero-weight band
      bin_band_[0][k] = std::min(n_bands_ - 1, std::max(0, k < nb / 2 ? 0 : n_bands_ - 1));
      bin_weight_[0][k] = 0.0f;
    }
  // Autocorrelation lags (samples) on a log grid of f0, deduplicated.
  std::vector<int> lags;
  if (!params_.pitch_levels.empty()) {
    for (int i = 0; i < params_.pitch_lags; ++i) {
      const double f0 = params_.pitch_f_max *
          std::pow(params_.pitch_f_min / params_.pitch_f_max,
                   i / std::max(1.0, params_.pitch_lags - 1.0));
      const int lag = static_cast<int>(std::lround(params_.sample_rate / f0));
      if (lags.empty() || lags.back() != lag) lags.push_back(lag);
    }
  }
  const int width = last_bin_ - first_bin_;
  cos_.resize(static_cast<Eigen::Index>(lags.size()), width);
  for (size_t i = 0; i < lags.size(); ++i)
    for (int k = 0; k < width; ++k)
      cos_(static_cast<Eigen::Index>(i), k) = static_cast<float>(
          std::cos(kTwoPi * (first_bin_ + k) * lags[i] / params_.frame_length));
  dims_ = n_bands_ * static_cast<int>(params_.levels_db.size()) +
          (params_.slope_plane ? n_bands_ - 1 : 0) +
          static_cast<int>(lags.size() * params_.pitch_levels.size());
}

bool SpectrumBinarizer::encode(const float* magnitude, FrameCode& code) const {
  code.levels_set.assign(n_bands_, 0);
  code.other.clear();
  code.missing.clear();
  code.missing_bits = 0;
  code.silent = true;
  thread_local std::vector<float> level, present;
  thread_local Eigen::VectorXf power;
  level.assign(n_bands_, 0.0f);
  present.assign(n_bands_, 0.0f);
  const bool pitch = cos_.rows() > 0;
  if (pitch) power.resize(last_bin_ - first_bin_);
  double total = 0.0;
  for (int k = first_bin_; k < last_bin_; ++k) {
    const float p = magnitude[k] * magnitude[k];
    if (pitch) power[k - first_bin_] = p;
    if (!(p > 0.0f)) continue;  // a bin FBS gave to another source carries no information
    total += p;
    level[bin_band_[0][k]] += bin_weight_[0][k] * p;  // every in-band bin has a first band
    present[bin_band_[0][k]] += bin_weight_[0][k];
    if (bin_band_[1][k] >= 0) {
      level[bin_band_[1][k]] += bin_weight_[1][k] * p;
      present[bin_band_[1][k]] += bin_weight_[1][k];
    }
  }
  if (!(total > 0.0)) return false;  // silent (or FBS gave this source no bin): no bit set
  code.silent = false;
  // Level over the band's present bins; bands with none are missing. Without marginalization
  // every band is present and an emptied bin simply adds no power.
  if (!params_.marginalize_missing)
    for (int b = 0; b < n_bands_; ++b) present[b] = band_weight_[b];
  float peak = 0.0f;
  for (int b = 0; b < n_bands_; ++b) {
    if (present[b] > 0.0f) level[b] *= band_weight_[b] / present[b];
    peak = std::max(peak, level[b]);
  }
  double mean = 0.0;
  int n_present = 0;
  for (int b = 0; b < n_bands_; ++b) {
    if (!(present[b] > 0.0f)) continue;
    level[b] = 10.0f * std::log10(std::max(level[b], peak * 1e-6f));  // floor 60 dB under peak
    mean += level[b];
    ++n_present;
  }
  mean /= std::max(1, n_present);
  const double reference = params_.peak_reference ? 10.0 * std::log10(peak) : mean;
  const int n_levels = static_cast<int>(params_.levels_db.size());
  for (int b = 0; b < n_bands_; ++b) {
    if (!(present[b] > 0.0f)) {
      code.levels_set[b] = -1;
      code.missing_bits += n_levels;
      continue;
    }
    int c = 0;
    while (c < n_levels && level[b] > static_cast<float>(reference + params_.levels_db[c])) ++c;
    code.levels_set[b] = c;
  }
  int offset = n_levels * n_bands_;
  if (params_.slope_plane) {
    for (int b = 1; b < n_bands_; ++b) {
      if (code.levels_set[b] < 0 || code.levels_set[b - 1] < 0) {
        code.missing.push_back(offset + b - 1);
        ++code.missing_bits;
      } else if (level[b] > level[b - 1]) {
        code.other.push_back(offset + b - 1);
      }
    }
    offset += n_bands_ - 1;
  }
  if (pitch) {
    // Pitch plane: normalised autocorrelation of the in-band power spectrum at the f0 lags.
    const Eigen::VectorXf r = (cos_ * power) / static_cast<float>(total);
    for (double lvl : params_.pitch_levels) {
      for (Eigen::Index i = 0; i < r.size(); ++i)
        if (r[i] > lvl) code.other.push_back(offset + static_cast<int>(i));
      offset += static_cast<int>(r.size());
    }
  }
  return true;
}

int SpectrumBinarizer::set_bits(const float* magnitude, std::vector<int>& out) const {
  thread_local FrameCode code;
  out.clear();
  if (!encode(magnitude, code)) return 0;
  for (int b = 0; b < n_bands_; ++b)  // a missing band reads as no bit set here
    for (int j = 0; j < code.levels_set[b]; ++j) out.push_back(j * n_bands_ + b);
  out.insert(out.end(), code.other.begin(), code.other.end());
  return static_cast<int>(out.size());
}

BinaryFrames SpectrumBinarizer::binarize(const Eigen::Ref<const SpectrumRows>& mags) const {
  if (mags.cols() != bins())
    throw std::invalid_argument("binarize expects " + std::to_string(bins()) + " bins per frame");
  BinaryFrames out = BinaryFrames::Zero(mags.rows(), dims_);
  std::vector<int> bits;
  for (Eigen::Index i = 0; i < mags.rows(); ++i) {
    set_bits(mags.row(i).data(), bits);
    for (int j : bits) out(i, j) = 1.0f;
  }
  return out;
}

KMeansResult kmeans(const Eigen::Ref<const BinaryFrames>& data, int k, std::uint64_t seed,
                    int max_iterations) {
  const Eigen::Index n = data.rows();
  if (k < 1 || n < k) throw std::invalid_argument("k-means needs at least k frames");
  std::mt19937_64 rng(seed);
  KMeansResult res;
  res.centroids.resize(k, data.cols());
  const Eigen::VectorXf sq = data.rowwise().squaredNorm();
  // k-means++: each next seed drawn with probability proportional to D(x)^2.
  std::uniform_int_distribution<Eigen::Index> pick(0, n - 1);
  res.centroids.row(0) = data.row(pick(rng));
  Eigen::VectorXf d2 = (data.rowwise() - res.centroids.row(0)).rowwise().squaredNorm();
  for (int c = 1; c < k; ++c) {
    const double sum = d2.cast<double>().sum();
    Eigen::Index chosen = pick(rng);
    if (sum > 0) {
      std::uniform_real_distribution<double> u(0.0, sum);
      double target = u(rng), acc = 0.0;
      for (Eigen::Index i = 0; i < n; ++i) {
        acc += d2[i];
        if (acc >= target) { chosen = i; break; }
      }
    }
    res.centroids.row(c) = data.row(chosen);
    d2 = d2.cwiseMin((data.rowwise() - res.centroids.row(c)).rowwise().squaredNorm());
  }
  res.assignment.assign(n, -1);
  for (int it = 0; it < max_iterations; ++it) {
    // ||x - c||^2 = |x|^2 - 2 x.c + |c|^2, one matrix product for all pairs.
    const Eigen::MatrixXf cross = data * res.centroids.transpose();
    const Eigen::VectorXf csq = res.centroids.rowwise().squaredNorm();
    bool changed = false;
    double distortion = 0.0;
    for (Eigen::Index i = 0; i < n; ++i) {
      Eigen::Index best = 0;
      const float di = ((-2.0f * cross.row(i)).transpose() + csq).minCoeff(&best) + sq[i];
      distortion += std::max(0.0f, di);
      if (res.assignment[i] != best) { res.assignment[i] = static_cast<int>(best); changed = true; }
    }
    res.distortion = distortion;
    res.iterations = it + 1;
    Eigen::MatrixXf sums = Eigen::MatrixXf::Zero(k, data.cols());
    std::vector<int> count(k, 0);
    for (Eigen::Index i = 0; i < n; ++i) {
      sums.row(res.assignment[i]) += data.row(i);
      ++count[res.assignment[i]];
    }
    for (int c = 0; c < k; ++c) {
      if (count[c] > 0) {
        res.centroids.row(c) = sums.row(c) / static_cast<float>(count[c]);
      } else {  // empty cluster: reseed at the frame farthest from its centroid
        Eigen::Index far = 0;
        Eigen::VectorXf dist(n);
        for (Eigen::Index i = 0; i < n; ++i)
          dist[i] = (data.row(i) - res.centroids.row(res.assignment[i])).squaredNorm();
        dist.maxCoeff(&far);
        res.centroids.row(c) = data.row(far);
        changed = true;
      }
    }
    if (!changed) break;
  }
  return res;
}

Eigen::MatrixXf PcmsModelSet::codeword_distances(const Eigen::Ref<const BinaryFrames>& x,
                                                 const Eigen::MatrixXf& codebook, double floor) {
  const float lo = static_cast<float>(floor), hi = 1.0f - lo;
  const Eigen::MatrixXf p = codebook.array().max(lo).min(hi).matrix();
  const Eigen::MatrixXf logit = (p.array() / (1.0f - p.array())).log().matrix();  // K x D
  const Eigen::VectorXf bias = -(1.0f - p.array()).log().matrix().rowwise().sum();
  // d = bias - x . logit  (Bernoulli negative log-likelihood).
  Eigen::MatrixXf d = -(x * logit.transpose());
  d.rowwise() += bias.transpose();
  return d;
}

PitchClusterMap PitchClusterMap::train(const std::string& label,
                                       const Eigen::Ref<const BinaryFrames>& x, int clusters,
                                       std::uint64_t seed, double threshold_sigmas,
                                       double probability_floor) {
  PitchClusterMap m;
  m.label = label;
  m.codebook = kmeans(x, clusters, seed).centroids;
  const Eigen::VectorXf own =
      PcmsModelSet::codeword_distances(x, m.codebook, probability_floor).rowwise().minCoeff();
  // "Pitch variance": the spread of the model's own frames around their codewords.
  m.spread_mean = own.mean();
  m.spread_std = std::sqrt((own.array() - m.spread_mean).square().mean());
  m.threshold = m.spread_mean + static_cast<float>(threshold_sigmas) * m.spread_std;
  return m;
}

double spectrum_level_db(const Eigen::Ref<const Eigen::VectorXf>& power) {
  const Eigen::Index n = power.size();
  if (n < 2) throw std::invalid_argument("spectrum_level_db: a spectrum of at least 2 bins");
  const double frame = 2.0 * static_cast<double>(n - 1);
  const double energy =
      (power[0] + power[n - 1] + 2.0 * power.segment(1, n - 2).cast<double>().sum()) / frame;
  return 10.0 * std::log10(energy / (frame * 0.375) + 1e-20);
}

PitchClusterMap train_class_model(const std::string& label, int index,
                                  const Eigen::Ref<const SpectrumRows>& magnitudes,
                                  const SpectrumBinarizer& binarizer,
                                  const PcmsTrainingParams& training, double probability_floor) {
  if (label == "unknown")
    throw std::invalid_argument("'unknown' is reserved for rejected frames; rename that class");
  if (magnitudes.rows() < training.clusters) {
    throw std::invalid_argument(
        "class '" + label + "' has " + std::to_string(magnitudes.rows()) +
        " frames above the silence floor (" + short_number(training.silence_floor_db) +
        " dBFS); at least " + std::to_string(training.clusters) +
        " (K) are needed - add audio or check that its files are not silent");
  }
  const BinaryFrames bits = binarizer.binarize(magnitudes);
  // One seed per class, so a model does not change when another class is added after it.
  return PitchClusterMap::train(label, bits, training.clusters,
                                static_cast<std::uint64_t>(training.seed) + 7919ull * index,
                                training.threshold_sigmas, probability_floor);
}

PcmsModelSet::PcmsModelSet(const BinarizerParams& binarizer, std::vector<PitchClusterMap> models,
                           const DecisionParams& decision)
    : binarizer_(binarizer), models_(std::move(models)), decision_(decision) {
  if (models_.size() < 1) throw std::invalid_argument("a PCMs model set needs at least one model");
  clusters_ = static_cast<int>(models_.front().codebook.rows());
  for (const auto& m : models_) {
    if (m.codebook.rows() != clusters_)
      throw std::invalid_argument("model '" + m.label + "' has " +
                                  std::to_string(m.codebook.rows()) + " codewords, expected " +
                                  std::to_string(clusters_));
    if (m.codebook.cols() != binarizer_.dims())
      throw std::invalid_argument("model '" + m.label + "' codewords have " +
                                  std::to_string(m.codebook.cols()) + " bits but the binarizer " +
                                  "makes " + std::to_string(binarizer_.dims()));
  }
  prepare();
}

void PcmsModelSet::set_decision(const DecisionParams& d) {
  decision_ = d;
  prepare();
}

void PcmsModelSet::prepare() {
  const int nm = static_cast<int>(models_.size()), k = clusters_, dims = binarizer_.dims();
  weights_.resize(dims, nm * k);
  bit_bias_.resize(dims, nm * k);
  bias_.resize(nm * k);
  thresholds_.resize(nm);
  const float lo = static_cast<float>(decision_.probability_floor), hi = 1.0f - lo;
  for (int m = 0; m < nm; ++m) {
    const Eigen::ArrayXXf p = models_[m].codebook.array().max(lo).min(hi);
    weights_.middleCols(m * k, k) = (p / (1.0f - p)).log().matrix().transpose();
    bit_bias_.middleCols(m * k, k) = -(1.0f - p).log().matrix().transpose();
    bias_.segment(m * k, k) = -(1.0f - p).log().rowwise().sum().matrix();
    thresholds_[m] = models_[m].threshold * static_cast<float>(decision_.unknown_scale);
  }
  const int nb = binarizer_.bands();
  const int nl = static_cast<int>(binarizer_.params().levels_db.size());
  cumulative_.setZero(static_cast<Eigen::Index>(nb) * (nl + 1), nm * k);
  band_bias_.setZero(nb, nm * k);
  for (int b = 0; b < nb; ++b)
    for (int j = 0; j < nl; ++j) band_bias_.row(b) += bit_bias_.row(j * nb + b);
  for (int b = 0; b < nb; ++b)
    for (int c = 1; c <= nl; ++c)
      cumulative_.row(b * (nl + 1) + c) =
          cumulative_.row(b * (nl + 1) + c - 1) + weights_.row((c - 1) * nb + b);
}

void PcmsModelSet::model_distances(const SpectrumBinarizer::FrameCode& code,
                                   Eigen::VectorXf& out) const {
  thread_local Eigen::VectorXf acc;
  acc = bias_;
  const int nb = binarizer_.bands();
  const int stride = static_cast<int>(binarizer_.params().levels_db.size()) + 1;
  for (int b = 0; b < nb; ++b) {
    const int c = code.levels_set[b];
    if (c > 0) acc -= cumulative_.row(b * stride + c).transpose();
    else if (c < 0) acc -= band_bias_.row(b).transpose();  // missing band: marginalized
  }
  for (int j : code.other) acc -= weights_.row(j).transpose();  // one contiguous row per bit
  for (int j : code.missing) acc -= bit_bias_.row(j).transpose();
  const int nm = static_cast<int>(models_.size());
  out.resize(nm);
  for (int m = 0; m < nm; ++m) out[m] = acc.segment(m * clusters_, clusters_).minCoeff();
}

Identification PcmsModelSet::decide(const Eigen::VectorXf& d, float counted_fraction) const {
  Identification r;
  Eigen::Index best = 0;
  r.distance = d.minCoeff(&best);
  r.nearest = static_cast<int>(best);
  r.second = std::numeric_limits<float>::infinity();
  for (Eigen::Index m = 0; m < d.size(); ++m)
    if (m != best) r.second = std::min(r.second, d[m]);
  r.margin = d.size() > 1 ? r.second - r.distance : std::numeric_limits<float>::infinity();
  const bool close = r.distance <= thresholds_[best] * counted_fraction;
  const bool clear = r.margin >= decision_.min_margin;
  r.model = close && clear ? r.nearest : -1;
  return r;
}

Identification PcmsModelSet::silent() {
  Identification r;  // silent input: nothing to identify, infinitely far from every model
  r.distance = std::numeric_limits<float>::infinity();
  r.second = r.distance;
  return r;
}

Identification PcmsModelSet::identify(const float* magnitude) const {
  thread_local SpectrumBinarizer::FrameCode code;
  thread_local Eigen::VectorXf d;
  if (!binarizer_.encode(magnitude, code)) return silent();
  model_distances(code, d);
  const int dims = binarizer_.dims();
  return decide(d, static_cast<float>(dims - code.missing_bits) / static_cast<float>(dims));
}

std::vector<Identification> PcmsModelSet::identify_batch(
    const Eigen::Ref<const SpectrumRows>& mags) const {
  Eigen::MatrixXf unused;
  return identify_with_distances(mags, unused);
}

std::vector<Identification> PcmsModelSet::identify_with_distances(
    const Eigen::Ref<const SpectrumRows>& mags, Eigen::MatrixXf& distances) const {
  if (mags.cols() != binarizer_.bins())
    throw std::invalid_argument("identify expects " + std::to_string(binarizer_.bins()) + " bins");
  std::vector<Identification> out;
  out.reserve(static_cast<size_t>(mags.rows()));
  distances.resize(mags.rows(), static_cast<Eigen::Index>(models_.size()));
  SpectrumBinarizer::FrameCode code;
  Eigen::VectorXf d;
  const int dims = binarizer_.dims();
  for (Eigen::Index i = 0; i < mags.rows(); ++i) {
    if (!binarizer_.encode(mags.row(i).data(), code)) {
      out.push_back(silent());
      distances.row(i).setConstant(std::numeric_limits<float>::infinity());
      continue;
    }
    model_distances(code, d);
    distances.row(i) = d.transpose();
    out.push_back(decide(d, static_cast<float>(dims - code.missing_bits) / static_cast<float>(dims)));
  }
  return out;
}

double PcmsModelSet::time_identify(const Eigen::Ref<const SpectrumRows>& mags,
                                   int repeats) const {
  if (mags.cols() != binarizer_.bins())
    throw std::invalid_argument("identify expects " + std::to_string(binarizer_.bins()) + " bins");
  volatile int sink = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (int r = 0; r < repeats; ++r)
    for (Eigen::Index i = 0; i < mags.rows(); ++i)
      sink = sink + identify(mags.row(i).data()).nearest;
  const std::chrono::duration<double> dt = std::chrono::steady_clock::now() - t0;
  return dt.count() / (static_cast<double>(repeats) * std::max<Eigen::Index>(1, mags.rows()));
}

Eigen::MatrixXf PcmsModelSet::distances(const Eigen::Ref<const SpectrumRows>& mags) const {
  if (mags.cols() != binarizer_.bins())
    throw std::invalid_argument("distances expects " + std::to_string(binarizer_.bins()) + " bins");
  Eigen::MatrixXf out;
  identify_with_distances(mags, out);
  return out;
}

}  // namespace soundmap
