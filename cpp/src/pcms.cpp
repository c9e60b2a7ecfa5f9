// Pitch-Cluster-Maps identification (paper III-B); the rules are documented in pcms.hpp.
#include "soundmap/pcms.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>

namespace soundmap {

namespace {
constexpr double kPi = 3.14159265358979323846;
}

SpectrumBinarizer::SpectrumBinarizer(const BinarizerParams& params) : params_(params) {
  const double df = static_cast<double>(params_.sample_rate) / params_.frame_length;
  if (params_.f_min <= 0 || params_.f_max <= params_.f_min || params_.f_max > params_.sample_rate / 2.0)
    throw std::invalid_argument("PCMs band must satisfy 0 < f_min < f_max <= fs/2");
  if (params_.bands_per_octave < 1) throw std::invalid_argument("bands_per_octave must be >= 1");
  // Pitch grid: 1/bands_per_octave octave wherever the FFT resolves it, one bin per band below.
  edges_.push_back(params_.f_min);
  const double ratio = std::pow(2.0, 1.0 / params_.bands_per_octave);
  while (edges_.back() < params_.f_max)
    edges_.push_back(std::min(params_.f_max, std::max(edges_.back() * ratio, edges_.back() + df)));
  // A last band narrower than one bin may hold none: merge it into its neighbour.
  if (edges_.size() > 2 && edges_.back() - edges_[edges_.size() - 2] < df)
    edges_.erase(edges_.end() - 2);
  n_bands_ = static_cast<int>(edges_.size()) - 1;
  const int nb = bins();
  band_of_bin_.assign(nb, -1);
  band_count_.assign(n_bands_, 0.0f);
  int b = 0;
  first_bin_ = nb;
  last_bin_ = 0;
  for (int k = 0; k < nb; ++k) {
    const double f = k * df;
    if (f < params_.f_min || f >= params_.f_max) continue;
    while (b < n_bands_ - 1 && f >= edges_[b + 1]) ++b;
    band_of_bin_[k] = b;
    band_count_[b] += 1.0f;
    first_bin_ = std::min(first_bin_, k);
    last_bin_ = std::max(last_bin_, k + 1);
  }
  // Every band is at least one bin wide, so it holds a bin.
  for (int i = 0; i < n_bands_; ++i)
    if (band_count_[i] == 0) throw std::logic_error("PCMs band grid has an empty band");
  // Autocorrelation lags (samples) on a log grid of f0, deduplicated.
  std::vector<int> lags;
  for (int i = 0; i < params_.pitch_lags; ++i) {
    const double f0 = params_.pitch_f_max *
        std::pow(params_.pitch_f_min / params_.pitch_f_max, i / std::max(1.0, params_.pitch_lags - 1.0));
    const int lag = static_cast<int>(std::lround(params_.sample_rate / f0));
    if (lags.empty() || lags.back() != lag) lags.push_back(lag);
  }
  const int width = last_bin_ - first_bin_;
  cos_.resize(static_cast<Eigen::Index>(lags.size()), width);
  for (size_t i = 0; i < lags.size(); ++i)
    for (int k = 0; k < width; ++k)
      cos_(static_cast<Eigen::Index>(i), k) = static_cast<float>(
          std::cos(2.0 * kPi * (first_bin_ + k) * lags[i] / params_.frame_length));
  dims_ = n_bands_ * static_cast<int>(params_.envelope_db.size() + (params_.median_plane ? 1 : 0)) +
          static_cast<int>(lags.size() * params_.pitch_levels.size());
}

int SpectrumBinarizer::set_bits(const float* magnitude, std::vector<int>& out) const {
  out.clear();
  // Band levels (dB) from mean band power.
  thread_local std::vector<float> level, sorted;
  thread_local Eigen::VectorXf power;
  level.assign(n_bands_, 0.0f);
  const int width = last_bin_ - first_bin_;
  power.resize(width);
  double total = 0.0;
  for (int k = first_bin_; k < last_bin_; ++k) {
    const float p = magnitude[k] * magnitude[k];
    power[k - first_bin_] = p;
    total += p;
    level[band_of_bin_[k]] += p;
  }
  if (!(total > 0.0)) return 0;  // silent (or FBS gave this source no bin): no bit set
  float peak = -std::numeric_limits<float>::infinity();
  for (int b = 0; b < n_bands_; ++b) {
    level[b] = 10.0f * std::log10(level[b] / band_count_[b] + 1e-30f);
    peak = std::max(peak, level[b]);
  }
  int offset = 0;
  for (double step : params_.envelope_db) {
    const float t = peak - static_cast<float>(step);
    for (int b = 0; b < n_bands_; ++b)
      if (level[b] > t) out.push_back(offset + b);
    offset += n_bands_;
  }
  if (params_.median_plane) {
    sorted = level;
    std::nth_element(sorted.begin(), sorted.begin() + n_bands_ / 2, sorted.end());
    const float med = sorted[n_bands_ / 2];
    for (int b = 0; b < n_bands_; ++b)
      if (level[b] > med) out.push_back(offset + b);
    offset += n_bands_;
  }
  // Pitch plane: normalised autocorrelation of the in-band power spectrum at the f0 lags.
  const Eigen::VectorXf r = (cos_ * power) / static_cast<float>(total);
  for (double lvl : params_.pitch_levels) {
    for (Eigen::Index i = 0; i < r.size(); ++i)
      if (r[i] > lvl) out.push_back(offset + static_cast<int>(i));
    offset += static_cast<int>(r.size());
  }
  return static_cast<int>(out.size());
}

BinaryFrames SpectrumBinarizer::binarize(const Eigen::Ref<const Eigen::MatrixXf>& mags) const {
  if (mags.cols() != bins())
    throw std::invalid_argument("binarize expects " + std::to_string(bins()) + " bins per frame");
  BinaryFrames out = BinaryFrames::Zero(mags.rows(), dims_);
  std::vector<int> bits;
  Eigen::VectorXf row(bins());
  for (Eigen::Index i = 0; i < mags.rows(); ++i) {
    row = mags.row(i).transpose();
    set_bits(row.data(), bits);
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
  bias_.resize(nm * k);
  thresholds_.resize(nm);
  const float lo = static_cast<float>(decision_.probability_floor), hi = 1.0f - lo;
  for (int m = 0; m < nm; ++m) {
    const Eigen::ArrayXXf p = models_[m].codebook.array().max(lo).min(hi);
    weights_.middleCols(m * k, k) = (p / (1.0f - p)).log().matrix().transpose();
    bias_.segment(m * k, k) = -(1.0f - p).log().rowwise().sum().matrix();
    thresholds_[m] = models_[m].threshold * static_cast<float>(decision_.unknown_scale);
  }
}

void PcmsModelSet::model_distances(const std::vector<int>& bits, Eigen::VectorXf& out) const {
  thread_local Eigen::VectorXf acc;
  acc = bias_;
  for (int j : bits) acc -= weights_.row(j).transpose();  // one contiguous row per set bit
  const int nm = static_cast<int>(models_.size());
  out.resize(nm);
  for (int m = 0; m < nm; ++m) out[m] = acc.segment(m * clusters_, clusters_).minCoeff();
}

Identification PcmsModelSet::decide(const Eigen::VectorXf& d) const {
  Identification r;
  Eigen::Index best = 0;
  r.distance = d.minCoeff(&best);
  r.nearest = static_cast<int>(best);
  r.second = std::numeric_limits<float>::infinity();
  for (Eigen::Index m = 0; m < d.size(); ++m)
    if (m != best) r.second = std::min(r.second, d[m]);
  r.margin = d.size() > 1 && r.second > 0 ? (r.second - r.distance) / r.second : 1.0f;
  const bool close = r.distance <= thresholds_[best];
  const bool clear = r.margin >= decision_.min_margin;
  r.model = close && clear ? r.nearest : -1;
  return r;
}

Identification PcmsModelSet::identify(const float* magnitude) const {
  thread_local std::vector<int> bits;
  thread_local Eigen::VectorXf d;
  if (binarizer_.set_bits(magnitude, bits) == 0) {
    Identification r;  // silent input: nothing to identify
    r.distance = std::numeric_limits<float>::infinity();
    r.second = r.distance;
    return r;
  }
  model_distances(bits, d);
  return decide(d);
}

std::vector<Identification> PcmsModelSet::identify_batch(
    const Eigen::Ref<const Eigen::MatrixXf>& mags) const {
  if (mags.cols() != binarizer_.bins())
    throw std::invalid_argument("identify expects " + std::to_string(binarizer_.bins()) + " bins");
  std::vector<Identification> out;
  out.reserve(mags.rows());
  Eigen::VectorXf row(mags.cols());
  for (Eigen::Index i = 0; i < mags.rows(); ++i) {
    row = mags.row(i).transpose();
    out.push_back(identify(row.data()));
  }
  return out;
}

Eigen::MatrixXf PcmsModelSet::distances(const Eigen::Ref<const Eigen::MatrixXf>& mags) const {
  Eigen::MatrixXf out(mags.rows(), static_cast<Eigen::Index>(models_.size()));
  std::vector<int> bits;
  Eigen::VectorXf row(mags.cols()), d;
  for (Eigen::Index i = 0; i < mags.rows(); ++i) {
    row = mags.row(i).transpose();
    if (binarizer_.set_bits(row.data(), bits) == 0) {
      out.row(i).setConstant(std::numeric_limits<float>::infinity());
      continue;
    }
    model_distances(bits, d);
    out.row(i) = d.transpose();
  }
  return out;
}

}  // namespace soundmap
