// Pitch-Cluster-Maps sound identification (paper III-B, ref. [10]; VI-A: 16 models, K = 15).
//
// A 64-ms frame's spectrum is binarized (SpectrumBinarizer), each sound model is a k-means
// codebook of binarized spectra (PitchClusterMap), and a frame gets the label of the model with
// the smallest distance, or "unknown" when that distance exceeds the model's own threshold
// ("pitch variance") or the runner-up model is nearly as close (PcmsModelSet).
//
// Binarization rule (documented choice, see README "PCMs"):
//   * bands: `bands` triangular filters equally spaced on the mel (perceived-pitch) scale from
//     f_min to f_max; band level L_b = 10 log10(sum_k w_bk |X_k|^2);
//   * level planes: bit (b, j) = L_b > R + levels_db[j] - a thermometer code of the spectral
//     envelope around a frame-adaptive reference R, so the bits do not depend on the source's
//     loudness. R = mean_b(L) (clean input) or, with peak_reference, R = max_b(L): bits then
//     mark the bands within |levels_db| of the frame's strongest band, which background noise
//     and leakage 15-30 dB down leave alone (the mean of log levels moves with whatever fills
//     the quiet bands, so in a noisy room the whole code shifts);
//   * slope plane: bit b = L_b > L_{b-1} (where the envelope rises: its peaks and valleys);
//   * FBS-separated spectra are exactly zero in bins given to other sources: a band's level is
//     taken over its non-zero bins only, and a band with none is *missing*: its bits are
//     marginalized out of the distance (neither 0 nor 1), and the model thresholds shrink in
//     proportion to the bits left (marginalize_missing; otherwise such a band simply reads as
//     below every level: the other source was stronger there);
//   * optional pitch plane (off by default, pitch_levels empty): the normalised autocorrelation
//     r(tau) = sum_k |X_k|^2 cos(2 pi k tau / N) / sum_k |X_k|^2 at log-spaced lags for
//     f0 = pitch_f_min .. pitch_f_max, bits r > each of pitch_levels.
// Distance: the cluster centroids are bit probabilities p (the "centered spectrum" of the
// cluster); d(x, c) = -sum_i [x_i log p_i + (1 - x_i) log(1 - p_i)] (Bernoulli negative
// log-likelihood, nats), which is linear in x: a_c - sum_{i: x_i = 1} w_ci. Identification thus
// adds one precomputed row of (models x K) weights per set bit: a few microseconds.
#pragma once

#include <Eigen/Core>
#include <complex>
#include <cstdint>
#include <string>
#include <vector>

#include "soundmap/params.hpp"

namespace soundmap {

/// The binarized spectrum of PCMs (see the rule above); config section [pcms].
#define SOUNDMAP_BINARIZER_PARAMS(X)                                                             \
  X(int, sample_rate, 16000, "-", "Hz", 1.0, kInf, "the frames' rate (set by soundmap.pcms)")   \
  X(int, frame_length, 1024, "-", "samples", 16.0, kInf, "the frames' length (set by soundmap.pcms)") \
  X(double, f_min, 100.0, "", "Hz", 0.0, kInf, "band of the binarized spectrum")               \
  X(double, f_max, 8000.0, "", "Hz", 0.0, kInf, "upper end of the binarized band")             \
  X(int, bands, 32, "", "", 2.0, kInf, "mel-spaced triangular bands on [f_min, f_max]")        \
  X(std::vector<double>, levels_db,                                                            \
    (std::vector<double>{-15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0}), "", "dB", -kInf, kInf,    \
    "level planes: bit for band level > frame reference level + each of these")               \
  X(bool, slope_plane, true, "", "", -kInf, kInf,                                              \
    "slope plane: bit where the level rises from the band below")                              \
  X(bool, peak_reference, false, "", "", -kInf, kInf,                                          \
    "level planes relative to the frame's strongest band instead of the mean band level: "     \
    "robust to room noise and FBS leakage (the room-condition models use it)")                 \
  X(bool, marginalize_missing, true, "", "", -kInf, kInf,                                      \
    "FBS-emptied bands: marginalized out of the distance (true) or read as all-zero bits")     \
  X(double, pitch_f_min, 62.0, "", "Hz", 0.0, kInf,                                            \
    "pitch plane: autocorrelation lags cover f0 in [pitch_f_min, pitch_f_max]")                \
  X(double, pitch_f_max, 500.0, "", "Hz", 0.0, kInf, "upper end of the pitch plane's f0")      \
  X(int, pitch_lags, 32, "", "", 1.0, kInf, "log-spaced lags of the pitch plane")              \
  X(std::vector<double>, pitch_levels, {}, "", "", -kInf, kInf,                                \
    "pitch plane bits: autocorrelation above each of these (empty: no pitch plane)")

struct BinarizerParams {
  SOUNDMAP_PARAMS(BinarizerParams, SOUNDMAP_BINARIZER_PARAMS)
};

/// Binarized spectrum: one 0/1 float per feature bit (float so Eigen products stay simple).
using BinaryFrames = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
/// Magnitude spectra, one frame per row (row-major: numpy's layout, one contiguous frame).
using SpectrumRows = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

/// Spectrum -> bits (rule in the header comment). Accepts magnitudes (513 bins).
class SpectrumBinarizer {
 public:
  explicit SpectrumBinarizer(const BinarizerParams& params = {});
  const BinarizerParams& params() const { return params_; }
  int bins() const { return params_.frame_length / 2 + 1; }
  int bands() const { return n_bands_; }
  int dims() const { return dims_; }
  /// Band centre frequencies in Hz (bands() values).
  const std::vector<double>& centres() const { return centres_; }
  /// One frame's bits in compact form: level planes are a thermometer code (bit j of band b is
  /// set for j < levels_set[b], levels_db being sorted), the other bits are listed.
  struct FrameCode {
    std::vector<int> levels_set;  ///< per band: how many level bits are set; -1 = band missing
    std::vector<int> other;       ///< indices of set slope/pitch bits
    std::vector<int> missing;     ///< slope bits next to a missing band (unknown, marginalized)
    int missing_bits = 0;         ///< bits of missing bands, all planes
    bool silent = true;
  };
  /// Encode one frame (magnitude spectrum, bins() values). Returns false for a silent frame.
  bool encode(const float* magnitude, FrameCode& code) const;
  /// Set-bit indices of one frame. Returns their count; 0 for a silent frame.
  int set_bits(const float* magnitude, std::vector<int>& out) const;
  /// Rows: frames' magnitude spectra (n x bins) -> n x dims 0/1 matrix.
  BinaryFrames binarize(const Eigen::Ref<const SpectrumRows>& magnitudes) const;

 private:
  BinarizerParams params_;
  std::vector<double> centres_;
  // Each in-band bin feeds at most two triangular filters: (band, weight) pairs.
  std::vector<int> bin_band_[2];
  std::vector<float> bin_weight_[2];
  std::vector<float> band_weight_;  ///< total filter weight of each band
  int n_bands_ = 0;
  int first_bin_ = 0, last_bin_ = 0;
  Eigen::MatrixXf cos_;  ///< pitch lags x (last_bin - first_bin) cosine table
  int dims_ = 0;
};

/// k-means (Lloyd) with k-means++ seeding and a fixed seed; squared Euclidean distortion.
#define SOUNDMAP_KMEANS_FIELDS(X)                                                              \
  X(Eigen::MatrixXf, centroids, {}, "k x dims")                                                \
  X(std::vector<int>, assignment, {}, "cluster of each row")                                   \
  X(double, distortion, 0.0, "summed squared distance to the centroids")                       \
  X(int, iterations, 0, "Lloyd iterations run")

struct KMeansResult {
  SOUNDMAP_FIELDS(KMeansResult, SOUNDMAP_KMEANS_FIELDS)
};
KMeansResult kmeans(const Eigen::Ref<const BinaryFrames>& data, int k, std::uint64_t seed,
                    int max_iterations = 50);

/// One sound model: its K-codeword codebook and its unknown threshold (paper III-B).
struct PitchClusterMap {
  std::string label;
  Eigen::MatrixXf codebook;  ///< K x dims bit probabilities in [0, 1]
  float threshold = 0.0f;    ///< distances above this are not this model ("pitch variance")
  float spread_mean = 0.0f;  ///< mean and std of the training frames' own-model distances
  float spread_std = 0.0f;

  /// Train from binarized frames: k-means, then the spread of the frames' distances.
  static PitchClusterMap train(const std::string& label, const Eigen::Ref<const BinaryFrames>& x,
                               int clusters, std::uint64_t seed, double threshold_sigmas,
                               double probability_floor = 0.01);
};

/// How PCMs models are trained (paper VI-A: K = 15 per model); config section [pcms], read by
/// `soundmap pcms train` and `data prepare` (a run uses its model file's own settings).
#define SOUNDMAP_PCMS_TRAINING_PARAMS(X)                                                         \
  X(int, clusters, 15, "", "", 1.0, kInf, "codewords per model (paper VI-A: K = 15)")          \
  X(int, seed, 0, "", "", 0.0, kInf,                                                           \
    "k-means seed (class i of the set uses seed + 7919 i) and multi-condition seed")           \
  X(double, threshold_sigmas, 3.0, "", "", 0.0, kInf,                                          \
    "model threshold = mean + this * std of the training frames' own-model distances")         \
  X(double, silence_floor_db, -40.0, "", "dBFS", -kInf, kInf,                                  \
    "frame level below which frames are neither trained on nor identified")

struct PcmsTrainingParams {
  SOUNDMAP_PARAMS(PcmsTrainingParams, SOUNDMAP_PCMS_TRAINING_PARAMS)
};

/// RMS level (dBFS) of a 1024-sample frame from its Hann-windowed one-sided power spectrum
/// (Parseval; the periodic Hann window's mean power is 3/8).
double spectrum_level_db(const Eigen::Ref<const Eigen::VectorXf>& power);

/// The training recipe of class `index` of a model set (soundmap.pcms.PcmsModelSet.train and
/// map_recording both call it): `magnitudes` are its frames above the silence floor (n x 513);
/// binarize, then PitchClusterMap::train with K = training.clusters and the seed
/// training.seed + 7919 * index. Throws std::invalid_argument naming the class when the label is
/// the reserved "unknown" or it has fewer frames than K.
PitchClusterMap train_class_model(const std::string& label, int index,
                                  const Eigen::Ref<const SpectrumRows>& magnitudes,
                                  const SpectrumBinarizer& binarizer,
                                  const PcmsTrainingParams& training, double probability_floor);

/// One frame's PCMs decision.
#define SOUNDMAP_IDENTIFICATION_FIELDS(X)                                                        \
  X(int, model, -1, "index of the winning model, -1 = unknown")                                \
  X(int, nearest, -1, "nearest model even when rejected")                                      \
  X(float, distance, 0.0f, "to the nearest model (nats)")                                      \
  X(float, second, 0.0f, "to the runner-up model")                                             \
  X(float, margin, 0.0f, "second - distance (nats): log-likelihood ratio of the two")

struct Identification {
  SOUNDMAP_FIELDS(Identification, SOUNDMAP_IDENTIFICATION_FIELDS)
};

/// The identification decision; config section [pcms].
#define SOUNDMAP_DECISION_PARAMS(X)                                                              \
  X(double, unknown_scale, 1.0, "", "", 0.0, kInf, "multiplies each model's distance threshold") \
  X(double, min_margin, 8.0, "", "nats", 0.0, kInf,                                            \
    "log-likelihood ratio between the two nearest models; a runner-up closer than this -> "    \
    "unknown")                                                                                 \
  X(double, probability_floor, 0.01, "", "", 0.0, 0.5,                                         \
    "codeword bit probabilities clipped to [floor, 1 - floor]")

struct DecisionParams {
  SOUNDMAP_PARAMS(DecisionParams, SOUNDMAP_DECISION_PARAMS)
};

/// The model set and the nearest-codebook decision (paper III-B).
class PcmsModelSet {
 public:
  PcmsModelSet(const BinarizerParams& binarizer, std::vector<PitchClusterMap> models,
               const DecisionParams& decision = {});
  const SpectrumBinarizer& binarizer() const { return binarizer_; }
  const std::vector<PitchClusterMap>& models() const { return models_; }
  const DecisionParams& decision() const { return decision_; }
  void set_decision(const DecisionParams& d);
  int clusters() const { return clusters_; }

  /// Distances of one set of bits to every model (min over its codewords).
  void model_distances(const SpectrumBinarizer::FrameCode& code, Eigen::VectorXf& out) const;
  Identification identify(const float* magnitude) const;
  std::vector<Identification> identify_batch(const Eigen::Ref<const SpectrumRows>& mags) const;
  /// identify_batch and distances in one pass (each frame binarized once): the chain's call.
  std::vector<Identification> identify_with_distances(const Eigen::Ref<const SpectrumRows>& mags,
                                                      Eigen::MatrixXf& distances) const;
  /// Mean wall time (seconds) of identify() per frame over `repeats` passes of `mags`
  /// (measured here, without any binding overhead).
  double time_identify(const Eigen::Ref<const SpectrumRows>& mags, int repeats) const;
  /// Per-frame model distances (n x models) for evaluation curves.
  Eigen::MatrixXf distances(const Eigen::Ref<const SpectrumRows>& mags) const;
  /// Bernoulli negative log-likelihood of binarized frames to one codebook (n x K).
  static Eigen::MatrixXf codeword_distances(const Eigen::Ref<const BinaryFrames>& x,
                                            const Eigen::MatrixXf& codebook, double floor);

 private:
  void prepare();
  Identification decide(const Eigen::VectorXf& d, float counted_fraction) const;
  /// The identification of a frame with no energy to binarize.
  static Identification silent();
  SpectrumBinarizer binarizer_;
  std::vector<PitchClusterMap> models_;
  DecisionParams decision_;
  int clusters_ = 0;
  // weights_: dims x (models * K) log-odds per bit, bias_: per codeword (models * K).
  Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> weights_;
  // cumulative_: row b * (levels + 1) + c = sum of the weights of band b's first c level bits,
  // so a frame's whole thermometer code costs one row per band.
  Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> cumulative_;
  // -log(1 - p) per bit, and summed over each band's level bits: what a missing (marginalized)
  // bit or band takes back out of bias_.
  Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> bit_bias_, band_bias_;
  Eigen::VectorXf bias_;
  Eigen::VectorXf thresholds_;
};

}  // namespace soundmap
