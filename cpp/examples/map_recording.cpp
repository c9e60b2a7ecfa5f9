// map_recording: the whole audition chain of soundmap in C++, no Python - the labelled sound map
// of a recording made by a moving robot (paper Fig. 1 and IV-C). The chain is
// soundmap::AuditionChain (chain.hpp), the object the Python pipeline pushes hops through:
//
//   audio hop -> STFT -> DSBF -> MLF -> FBS -> PCMs identification of each separated spectrum
//   -> sound streams (eq. 1-3) + RANSAC triangulation (Table I) -> source map
//
// This file only parses arguments, reads and writes files:
//
//   map_recording --audio REC.wav --array ARRAY.json --poses POSES.csv
//                 (--models MODELS.pcms | --library DIR) --out OUTDIR [--seconds S]
//   map_recording --synthetic --array ARRAY.json --out OUTDIR     (built-in test scene)
//
// Inputs (the formats of `soundmap run`):
//   REC.wav     one channel per mic of ARRAY.json, 16 kHz (WAV/FLAC, anything libsndfile reads)
//   ARRAY.json  {"name": ..., "mics": [[x, y, z], ...]}, metres, robot frame (x forward, y left)
//   POSES.csv   header t,x,y,theta: s from the first audio sample, m and rad in the map frame,
//               strictly increasing, covering every frame centre t = (512 i + 512) / 16000;
//               an optional column health (tracking, uncertain, lost, ambiguous): frames whose
//               pose is lost or ambiguous are reported but not mapped, as in `soundmap run`
//   MODELS.pcms a PCMs model file (`soundmap pcms train`, `soundmap data prepare`): with the
//               model file `soundmap run` uses, the four outputs are byte-identical to its
//   DIR         sound library to train PCMs models from, in C++, on its clean clips:
//               DIR/<class>/train/*.wav (the layout `soundmap data prepare` writes, class order
//               from DIR/manifest.json) or DIR/<class>/*.wav (sorted)
// Outputs in OUTDIR (the formats of python/soundmap/results.py, so `soundmap evaluate OUTDIR
// --truth truth.json` scores them): map.json, estimates.csv, observations.csv, poses.csv. They
// are written to a scratch folder and renamed into place, so a failed run leaves nothing
// half-done. The timing and the real-time factor go to stdout. Every stage runs at the
// defaults of `soundmap config dump`; channel health (a Python stage) is not run here.
#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <complex>
#include <cstdarg>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <exception>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "soundmap/array_io.hpp"
#include "soundmap/chain.hpp"
#include "soundmap/constants.hpp"
#include "soundmap/pcms.hpp"
#include "soundmap/pcms_io.hpp"
#include "soundmap/pose_track.hpp"

using namespace soundmap;
namespace fs = std::filesystem;

namespace {

constexpr int kRate = 16000, kFrame = 1024, kHop = 512;
const std::string kUnknown = "unknown";

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

/// A user-fixable problem: printed as "map_recording: error: ..." with exit code 1.
struct InputError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// ------------------------------------------------------------------------------------ options

struct Options {
  std::string audio, array, poses, models, library, out;
  std::optional<double> seconds;
  bool synthetic = false;
};

const char* kUsage =
    "usage: map_recording --audio REC.wav --array ARRAY.json --poses POSES.csv\n"
    "                     (--models MODELS.pcms | --library DIR) --out OUTDIR [--seconds S]\n"
    "       map_recording --synthetic --array ARRAY.json --out OUTDIR [--seconds S]\n"
    "Runs DSBF -> MLF -> FBS -> PCMs -> streams -> RANSAC triangulation on a recording and\n"
    "writes OUTDIR/{map.json,estimates.csv,observations.csv,poses.csv} (soundmap run formats).\n"
    "  --audio     multichannel 16 kHz WAV/FLAC, channel i = mic i of the array file\n"
    "  --array     {\"name\": ..., \"mics\": [[x, y, z], ...]} (m, robot frame)\n"
    "  --poses     CSV header t,x,y,theta[,health] (s from the first sample; m, rad, map frame)\n"
    "  --models    a PCMs model file (the one `soundmap run` uses: the same outputs)\n"
    "  --library   DIR/<class>/train/*.wav or DIR/<class>/*.wav: PCMs training clips\n"
    "  --seconds   only the first S seconds of the audio\n"
    "  --synthetic a built-in 6-s scene (two harmonic sources, straight robot path, two\n"
    "              synthetic classes); fails unless both sources are mapped, labelled,\n"
    "              within 0.5 m\n";

Options parse_options(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw InputError(a + " needs a value\n" + kUsage);
      return argv[++i];
    };
    if (a == "--audio") o.audio = value();
    else if (a == "--array") o.array = value();
    else if (a == "--poses") o.poses = value();
    else if (a == "--models") o.models = value();
    else if (a == "--library") o.library = value();
    else if (a == "--out") o.out = value();
    else if (a == "--synthetic") o.synthetic = true;
    else if (a == "--seconds") {
      const std::string v = value();
      char* end = nullptr;
      const double s = std::strtod(v.c_str(), &end);
      if (end == v.c_str() || *end != '\0' || !(s > 0.0))
        throw InputError("--seconds must be a positive number of seconds, got '" + v + "'");
      o.seconds = s;
    } else {
      throw InputError("unknown argument '" + a + "'\n" + kUsage);
    }
  }
  if (o.array.empty() || o.out.empty()) throw InputError(std::string("--array and --out are required\n") + kUsage);
  if (o.synthetic) {
    if (!o.audio.empty() || !o.poses.empty() || !o.library.empty() || !o.models.empty())
      throw InputError("--synthetic makes its own audio, poses and library: drop --audio, "
                       "--poses, --models and --library");
  } else if (o.audio.empty() || o.poses.empty() || o.library.empty() == o.models.empty()) {
    throw InputError(std::string("give --audio, --poses and one of --models and --library (or "
                                 "--synthetic)\n") + kUsage);
  }
  return o;
}

// ------------------------------------------------------------------------------------ poses

std::vector<std::string> split_csv(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream ss(line);
  std::string cell;
  while (std::getline(ss, cell, ',')) {
    const auto b = cell.find_first_not_of(" \t\r");
    const auto e = cell.find_last_not_of(" \t\r");
    out.push_back(b == std::string::npos ? "" : cell.substr(b, e - b + 1));
  }
  return out;
}

PoseTrack read_poses_csv(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw InputError("poses file " + path + " does not exist or cannot be read");
  std::string line;
  if (!std::getline(in, line)) throw InputError(path + " is empty; expected header t,x,y,theta");
  const std::vector<std::string> header = split_csv(line);
  if (header.size() < 4 || header[0] != "t" || header[1] != "x" || header[2] != "y" ||
      header[3] != "theta") {
    throw InputError(path + ": header must start with t,x,y,theta, got '" + line + "'");
  }
  // An optional health column (soundmap.io.poses.HEALTH_STATES): lost / ambiguous frames are
  // kept out of the map, as `soundmap run` does.
  const auto health = std::find(header.begin() + 4, header.end(), "health");
  const size_t col = static_cast<size_t>(health - header.begin());
  PoseTrack p;
  int row = 1;
  while (std::getline(in, line)) {
    ++row;
    if (line.find_first_not_of(" \t\r,") == std::string::npos) continue;
    const std::vector<std::string> c = split_csv(line);
    if (c.size() < 4) throw InputError(path + ": row " + std::to_string(row) + " has fewer than 4 columns");
    double v[4];
    for (int k = 0; k < 4; ++k) {
      char* end = nullptr;
      v[k] = std::strtod(c[static_cast<size_t>(k)].c_str(), &end);
      if (c[static_cast<size_t>(k)].empty() || *end != '\0')
        throw InputError(path + ": row " + std::to_string(row) + ": '" + c[static_cast<size_t>(k)] +
                         "' is not a number");
      if (!std::isfinite(v[k]))
        throw InputError(path + ": row " + std::to_string(row) + " has a NaN or Inf value");
    }
    if (p.size() && !(v[0] > p.last_time())) {
      throw InputError(path + ": times must increase strictly; row " + std::to_string(row) +
                       " (t = " + c[0] + ") is not after the previous row. Sort the file by t.");
    }
    std::string h;
    if (health != header.end()) {
      if (c.size() <= col || c[col].empty()) {
        throw InputError(path + ": the health column is empty in some rows (row " +
                         std::to_string(row) + ")");
      }
      h = c[col];
    }
    try {
      p.add(v[0], v[1], v[2], v[3], h);
    } catch (const std::invalid_argument& e) {
      throw InputError(path + ": row " + std::to_string(row) + ": " + e.what());
    }
  }
  if (!p.size()) throw InputError(path + " has a header but no poses");
  return p;
}

// ------------------------------------------------------------------------------------ PCMs

struct LabelledClips {
  std::string label;
  std::vector<Eigen::VectorXf> signals;  ///< mono, 16 kHz
};

/// One PitchClusterMap per class from clean clips, at the [pcms] defaults (the structs of
/// pcms.hpp): each class's frames above the silence floor go to train_class_model, the recipe
/// soundmap.pcms.PcmsModelSet.train follows on clean clips. The room-condition models `soundmap
/// data prepare` ships also train on front-end-separated frames of simulated rooms
/// (soundmap.room_training, which needs the Python simulator), so this example's models are not
/// those.
PcmsModelSet train_models(const std::vector<LabelledClips>& classes) {
  if (classes.empty()) throw InputError("no classes to train");
  const BinarizerParams binarizer;
  const DecisionParams decision;
  const PcmsTrainingParams training;
  const SpectrumBinarizer binz(binarizer);
  const Stft stft(1);
  std::vector<PitchClusterMap> models;
  Spectra x;
  for (size_t i = 0; i < classes.size(); ++i) {
    std::vector<Eigen::VectorXf> rows;
    for (const Eigen::VectorXf& sig : classes[i].signals) {
      const Eigen::Index frames = sig.size() < kFrame ? 0 : (sig.size() - kFrame) / kHop + 1;
      for (Eigen::Index f = 0; f < frames; ++f) {
        stft.forward(sig.segment(f * kHop, kFrame).transpose(), x);
        const Eigen::VectorXf power = x.row(0).cwiseAbs2().transpose();
        if (spectrum_level_db(power) > training.silence_floor_db) rows.push_back(power.cwiseSqrt());
      }
    }
    SpectrumRows mags(static_cast<Eigen::Index>(rows.size()), binz.bins());
    for (size_t r = 0; r < rows.size(); ++r) mags.row(static_cast<Eigen::Index>(r)) = rows[r].transpose();
    try {
      models.push_back(train_class_model(classes[i].label, static_cast<int>(i), mags, binz,
                                         training, decision.probability_floor));
    } catch (const std::invalid_argument& e) {
      throw InputError(e.what());
    }
  }
  return PcmsModelSet(binarizer, std::move(models), decision);
}

Eigen::VectorXf mono(const Recording& r, const std::string& path) {
  if (r.sample_rate != kRate) {
    throw InputError(path + " is at " + std::to_string(r.sample_rate) +
                     " Hz; the library must be 16000 Hz (`soundmap data prepare` writes it so)");
  }
  return r.samples.colwise().mean().transpose();
}

/// DIR/<class>/train/*.wav (prepared library) or DIR/<class>/*.{wav,flac}. Class order: the
/// manifest's (= the order of the shipped models) if DIR/manifest.json exists, else sorted.
std::vector<LabelledClips> read_library(const std::string& dir) {
  const fs::path root(dir);
  if (!fs::is_directory(root)) throw InputError("library folder " + dir + " does not exist");
  std::vector<std::string> names;
  if (fs::is_regular_file(root / "manifest.json")) {
    std::ifstream in(root / "manifest.json");
    nlohmann::json m;
    try {
      in >> m;
      for (const auto& c : m.at("classes")) names.push_back(c.get<std::string>());
    } catch (const nlohmann::json::exception& e) {
      throw InputError((root / "manifest.json").string() + ": no \"classes\" list (" + e.what() + ")");
    }
  } else {
    for (const auto& e : fs::directory_iterator(root))
      if (e.is_directory()) names.push_back(e.path().filename().string());
    std::sort(names.begin(), names.end());
  }
  if (names.empty()) throw InputError(dir + " has no class sub-folders (expected DIR/<class>/*.wav)");
  std::vector<LabelledClips> out;
  for (const std::string& name : names) {
    fs::path d = root / name;
    if (fs::is_directory(d / "train")) d /= "train";
    if (!fs::is_directory(d)) throw InputError("class folder " + d.string() + " does not exist");
    std::vector<fs::path> files;
    for (const auto& e : fs::directory_iterator(d)) {
      std::string ext = e.path().extension().string();
      std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char ch) { return std::tolower(ch); });
      if (e.is_regular_file() && (ext == ".wav" || ext == ".flac")) files.push_back(e.path());
    }
    std::sort(files.begin(), files.end());
    if (files.empty()) throw InputError("class folder " + d.string() + " holds no WAV/FLAC files");
    LabelledClips c{name, {}};
    for (const fs::path& f : files) c.signals.push_back(mono(load_audio(f.string()), f.string()));
    out.push_back(std::move(c));
  }
  return out;
}

// ------------------------------------------------------------------------------------ synthetic

/// A harmonic sound with vibrato: f(t) = f0 (1 + depth sin(2 pi rate t)), harmonic h weighted
/// by gain(h f0); evaluated at any time, so delays to every mic are exact.
struct HarmonicSource {
  std::string label;
  double f0 = 200.0, vibrato_depth = 0.03, vibrato_rate = 5.0;
  double formant = 1000.0, formant_width = 1.0;  ///< log-Gaussian envelope, octaves
  double f_top = 4000.0, f_bottom = 0.0;  ///< Hz: harmonics outside are silent
  std::vector<std::complex<double>> phase;       ///< e^{j phi_h} per harmonic
  std::vector<double> gain;

  void prepare(std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0.0, kTwoPi);
    phase.clear();
    gain.clear();
    for (int h = 1; h * f0 * (1 + vibrato_depth) < f_top; ++h) {
      phase.push_back(std::polar(1.0, u(rng)));
      const double oct = std::log2(h * f0 / formant) / formant_width;
      gain.push_back(h * f0 < f_bottom ? 0.0 : std::exp(-0.5 * oct * oct) / std::sqrt(static_cast<double>(h)));
    }
  }
  double operator()(double t) const {
    // sum_h g_h Im(e^{j h psi} e^{j phi_h}), e^{j h psi} by recurrence (no sin per harmonic).
    const double psi =
        kTwoPi * f0 * (t - vibrato_depth * std::cos(kTwoPi * vibrato_rate * t) / (kTwoPi * vibrato_rate));
    const std::complex<double> z = std::polar(1.0, psi);
    std::complex<double> zh = z;
    double v = 0.0;
    for (size_t h = 0; h < gain.size(); ++h, zh *= z) v += gain[h] * (zh * phase[h]).imag();
    return v;
  }
};

struct SyntheticScene {
  Recording rec;
  PoseTrack poses;
  std::vector<LabelledClips> library;
  std::vector<std::pair<std::string, Eigen::Vector2d>> truth;
};

/// Two static harmonic sources heard by the array on a robot driving straight along y = 0 at
/// 0.5 m/s (heading 0); spherical propagation (delay and 1/r from each source to each mic at
/// each sample), white sensor noise. The training library holds other takes (other f0 and
/// vibrato) of the same two sound types.
SyntheticScene synthetic(const ArrayGeometry& g, double seconds) {
  SyntheticScene s;
  // Frequency-disjoint sound types (hum below 1.1 kHz, chime above 1.2 kHz), so that FBS's
  // W-disjoint assumption holds and each separated spectrum looks like its training clips.
  HarmonicSource hum{"hum", 150.0, 0.03, 4.0, 500.0, 1.0, 1100.0, 0.0, {}, {}};
  HarmonicSource chime{"chime", 600.0, 0.02, 6.0, 2500.0, 0.8, 5000.0, 1200.0, {}, {}};
  hum.prepare(1);
  chime.prepare(2);
  const Eigen::Vector2d src[2] = {{0.5, 2.0}, {-0.6, -2.2}};
  s.truth = {{hum.label, src[0]}, {chime.label, src[1]}};
  const double x0 = -1.5, speed = 0.5;
  for (int k = 0; k <= static_cast<int>(seconds * 100) + 1; ++k) s.poses.add(0.01 * k, x0 + speed * 0.01 * k, 0.0, 0.0);

  const int n = static_cast<int>(seconds * kRate);
  s.rec.sample_rate = kRate;
  s.rec.samples.setZero(g.size(), n);
  const Eigen::Matrix3Xd rel = g.mics().colwise() - g.centre();
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.0f, 0.003f);
  const HarmonicSource* sources[2] = {&hum, &chime};
  for (int m = 0; m < g.size(); ++m) {
    for (int i = 0; i < n; ++i) {
      const double t = static_cast<double>(i) / kRate;
      const Eigen::Vector2d mic(x0 + speed * t + rel(0, m), rel(1, m));  // heading 0: no rotation
      double v = 0.0;
      for (int k = 0; k < 2; ++k) {
        const double r = (mic - src[k]).norm();
        v += 0.08 * (*sources[k])(t - r / kSpeedOfSound) / r;
      }
      s.rec.samples(m, i) = static_cast<float>(v) + noise(rng);
    }
  }
  // Training takes: 2 s each, f0 and vibrato varied, mono at the array centre, with the noise
  // level the separated spectra have (per-mic noise / sqrt(32): DSBF averages the mics).
  for (const HarmonicSource* base : sources) {
    LabelledClips c{base->label, {}};
    for (int take = 0; take < 3; ++take) {
      HarmonicSource h = *base;
      h.f0 *= 0.94 + 0.06 * take;
      h.vibrato_rate *= 0.8 + 0.2 * take;
      h.prepare(10u + static_cast<std::uint32_t>(take));
      Eigen::VectorXf sig(2 * kRate);
      for (Eigen::Index i = 0; i < sig.size(); ++i)
        sig[i] = static_cast<float>(0.04 * h(static_cast<double>(i) / kRate)) + noise(rng) * 0.18f;
      c.signals.push_back(std::move(sig));
    }
    s.library.push_back(std::move(c));
  }
  return s;
}

// ------------------------------------------------------------------------------------ outputs

using Json = nlohmann::ordered_json;  // keys in soundmap.pipeline's order

std::string format(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
std::string format(const char* fmt, ...) {
  char buf[512];
  va_list ap;
  va_start(ap, fmt);
  const int n = std::vsnprintf(buf, sizeof buf, fmt, ap);
  va_end(ap);
  return std::string(buf, static_cast<size_t>(std::clamp(n, 0, static_cast<int>(sizeof buf) - 1)));
}

/// Python's round(x, digits): the nearest double to x correctly rounded to `digits` decimals
/// (printf rounds the exact binary value, as Python's dtoa does).
double py_round(double x, int digits) { return std::strtod(format("%.*f", digits, x).c_str(), nullptr); }

Json matrix2(const Eigen::Matrix2d& c) {
  return Json::array({Json::array({c(0, 0), c(0, 1)}), Json::array({c(1, 0), c(1, 1)})});
}

/// One source-map entry (soundmap.pipeline.map_source_json).
Json map_source_json(const MapSourceEntry& s) {
  Json j;
  j["id"] = s.id;
  j["label"] = s.label;
  j["kind"] = s.positioned ? "position" : "direction";
  if (s.positioned) {
    j["x"] = s.position.x();
    j["y"] = s.position.y();
    j["covariance"] = matrix2(s.covariance);
  } else {
    j["bearing"] = s.bearing;
    j["from"] = Json::array({s.from.x(), s.from.y()});
  }
  Json p = Json::object();
  for (const auto& [label, prob] : s.probabilities) p[label] = py_round(prob, 6);
  j["probabilities"] = p;
  j["first_seen"] = s.first_seen;
  j["last_seen"] = s.last_seen;
  j["observations"] = s.observations;
  j["residual"] = py_round(s.residual, 4);
  j["streams"] = s.streams;
  Json spans = Json::array();
  for (const auto& [a, b] : s.spans) spans.push_back(Json::array({a, b}));
  j["spans"] = spans;
  return j;
}

/// A stream's entry of map.json's history / streams (soundmap.pipeline._source_json): a
/// position is the stream's fused one when it has one.
Json source_json(const MappedSource& s) {
  Json j;
  j["id"] = s.id;
  j["label"] = s.label;
  const bool position = s.estimate.kind == EstimateKind::Position;
  j["kind"] = position ? "position" : "direction";
  Json votes = Json::object();
  for (const auto& [label, n] : s.votes) votes[label] = n;
  j["votes"] = votes;
  j["first_seen"] = s.first_seen;
  j["last_seen"] = s.last_seen;
  j["source_id"] = s.source_id;
  if (position) {
    const Eigen::Vector2d& p = s.has_fused ? s.fused_position : s.estimate.position;
    j["x"] = p.x();
    j["y"] = p.y();
    j["covariance"] = matrix2(s.has_fused ? s.fused_covariance : s.estimate.covariance);
  } else {
    j["bearing"] = s.estimate.bearing;
    j["reason"] = s.estimate.reason;
  }
  return j;
}

/// The four files of a run, in the number formats of python/soundmap/results.py (CSV rows end
/// in \r\n: Python's csv module writes them so).
struct Outputs {
  std::string estimates = "t,stream_id,label,kind,x,y,bearing,source_id\r\n";
  std::string observations = "t,azimuth_deg,power,fit_residual,label,distance,stream_id,pose_health\r\n";
  std::string poses = "t,x,y,theta,health\r\n";
  Json final_map;
  std::map<int, std::map<std::string, int>> per_stream;  ///< joined observations by pose health
  int frames = 0, detections = 0, identified = 0, dropped = 0, estimate_rows = 0, position_rows = 0;

  /// One frame's rows; `health`: the frame's pose health (the poses file's column).
  void add(const ChainFrame& f, const Pose2D& pose, const std::string& health) {
    ++frames;
    poses += format("%.4f,%.5f,%.5f,%.6f,%s\r\n", f.t, pose.x, pose.y, pose.theta, health.c_str());
    for (size_t k = 0; k < f.detections.size(); ++k) {
      const Detection& d = f.detections[k];
      const int sid = f.stream_ids[k];
      observations += format("%.4f,%.3f,%.6g,%.4f,%s,%.4f,%d,%s\r\n", f.t, d.azimuth_deg, d.power,
                             d.fit_residual, f.labels[k].c_str(),
                             static_cast<double>(f.identifications[k].distance), sid,
                             health.c_str());
      identified += f.identifications[k].model >= 0;
      dropped += sid < 0;
      if (sid >= 0) ++per_stream[sid][health];
    }
    detections += static_cast<int>(f.detections.size());
    for (const ChainEstimate& e : f.estimates) {
      estimates += format("%.4f,%d,%s,%s,%.4f,%.4f,", f.t, e.stream_id, e.label.c_str(),
                          e.position ? "position" : "direction", e.x, e.y);
      if (!std::isnan(e.bearing)) estimates += format("%.5f", e.bearing);
      estimates += format(",%d\r\n", e.source_id);
      position_rows += e.position;
    }
    estimate_rows += static_cast<int>(f.estimates.size());
  }

  /// map.json (soundmap.pipeline.final_map_json): the source map with each entry's pose
  /// health, the ended streams and the streams live at the end.
  void finish(const SoundMap& map) {
    Json sources = Json::array(), history = Json::array(), streams = Json::array();
    for (const MapSourceEntry& s : map.source_map().sources()) {
      Json j = map_source_json(s);
      std::map<std::string, int> n;
      for (const int sid : s.streams) {
        if (per_stream.count(sid)) {
          for (const auto& [h, count] : per_stream.at(sid)) n[h] += count;
        }
      }
      Json counts = Json::object();
      for (const std::string& h : PoseTrack::health_states()) {
        if (n.count(h)) counts[h] = n.at(h);
      }
      j["pose_health"] = counts;
      sources.push_back(j);
    }
    for (const MappedSource& s : map.history()) history.push_back(source_json(s));
    for (const MappedSource& s : map.sources()) streams.push_back(source_json(s));
    // The map sources found to be wall reflections (soundmap.mapping.map_reflections_json);
    // this tool is given no walls, so there are none, but the key is run's.
    Json reflections = Json::array();
    const std::vector<Wall>& walls = map.source_map().walls();
    for (const MapReflection& r : map.source_map().reflections()) {
      const Wall& w = walls.at(static_cast<size_t>(r.wall));
      Json j;
      j["id"] = r.id;
      j["of"] = r.of;
      j["wall"] = {{"a", {w.a.x(), w.a.y()}}, {"b", {w.b.x(), w.b.y()}},
                   {"normal", {w.normal.x(), w.normal.y()}}};
      j["image"] = {r.image.x(), r.image.y()};
      j["residual"] = py_round(r.residual, 4);
      j["observations"] = r.observations;
      j["first_seen"] = r.first_seen;
      j["last_seen"] = r.last_seen;
      j["streams"] = r.streams;
      reflections.push_back(j);
    }
    final_map["sources"] = sources;
    final_map["history"] = history;
    final_map["streams"] = streams;
    final_map["reflections"] = reflections;
  }
};

void write_text(const fs::path& p, const std::string& text) {
  std::ofstream f(p);
  f << text;
  if (!f) throw std::runtime_error("cannot write " + p.string());
}

void write_outputs(const Outputs& o, const fs::path& out) {
  const fs::path parent = out.has_parent_path() ? out.parent_path() : fs::path(".");
  fs::create_directories(parent);
  const fs::path tmp = parent / ("." + out.filename().string() + ".partial");
  fs::remove_all(tmp);
  fs::create_directories(tmp);
  write_text(tmp / "map.json", o.final_map.dump(1) + "\n");
  write_text(tmp / "estimates.csv", o.estimates);
  write_text(tmp / "observations.csv", o.observations);
  write_text(tmp / "poses.csv", o.poses);
  fs::remove_all(out);
  fs::rename(tmp, out);
}

// ------------------------------------------------------------------------------------ the chain

/// Every hop through the chain, as soundmap.pipeline.Pipeline.run: the pose at each frame's
/// time, then one push. Every stage at its defaults (= `soundmap config dump`'s).
Outputs run_chain(const ArrayGeometry& g, const Eigen::MatrixXf& samples, const PoseTrack& poses,
                  const PcmsModelSet& models, double& chain_ms) {
  AuditionChain chain(g, ChainParams{}, models);
  Outputs out;
  for (Eigen::Index k = 0; k < samples.cols() / kHop; ++k) {
    const double t = chain.next_time();
    const Pose2D pose = std::isnan(t) ? Pose2D{} : poses.at(t);
    const std::string health = std::isnan(t) ? "tracking" : poses.health_at(t);
    // A lost or ambiguous pose: the detections are reported but kept out of the map.
    const bool trusted = health != "lost" && health != "ambiguous";
    const auto t0 = Clock::now();
    const std::optional<ChainFrame> f =
        chain.push(samples.middleCols(k * kHop, kHop), pose, trusted);
    chain_ms += ms_since(t0);
    if (f) out.add(*f, pose, health);
  }
  out.finish(chain.map());
  return out;
}

void print_map(const Json& m) {
  for (const auto& s : m["sources"]) {
    const std::string label = s["label"].get<std::string>();
    const double p = s["probabilities"].value(label, 0.0);
    if (s["kind"] == "position") {
      std::printf("  source %3d %-16s %.2f  position (%6.2f, %6.2f) m  %d bearings, %zu streams\n",
                  s["id"].get<int>(), label.c_str(), p, s["x"].get<double>(), s["y"].get<double>(),
                  s["observations"].get<int>(), s["streams"].size());
    } else {
      std::printf("  source %3d %-16s %.2f  direction %7.1f deg from (%.2f, %.2f)  %d bearings\n",
                  s["id"].get<int>(), label.c_str(), p, s["bearing"].get<double>() * 180 / kPi,
                  s["from"][0].get<double>(), s["from"][1].get<double>(), s["observations"].get<int>());
    }
  }
  for (const char* part : {"streams", "history"}) {
    for (const auto& s : m[part]) {
      const std::string label = s["label"].get<std::string>();
      if (s["kind"] == "position") {
        const auto& c = s["covariance"];
        const double sd = std::sqrt(std::max(c[0][0].get<double>(), c[1][1].get<double>()));
        std::printf("  %-7s stream %3d %-16s position (%6.2f, %6.2f) m  +-%.2f m  seen %.2f-%.2f s\n",
                    part, s["id"].get<int>(), label.c_str(), s["x"].get<double>(), s["y"].get<double>(), sd,
                    s["first_seen"].get<double>(), s["last_seen"].get<double>());
      } else {
        const double b = s["bearing"].is_null() ? std::nan("") : s["bearing"].get<double>() * 180 / kPi;
        std::printf("  %-7s stream %3d %-16s direction %7.1f deg (%s)  seen %.2f-%.2f s\n", part,
                    s["id"].get<int>(), label.c_str(), b, s["reason"].get<std::string>().c_str(),
                    s["first_seen"].get<double>(), s["last_seen"].get<double>());
      }
    }
  }
}

struct Timing {
  double load = 0, train = 0, write = 0;
};

int run(const Options& o) {
  Timing timing;
  auto t0 = Clock::now();
  const ArrayGeometry g = load_array_json(o.array);
  Recording rec;
  PoseTrack poses;
  std::vector<LabelledClips> library;
  std::optional<SyntheticScene> scene;
  if (o.synthetic) {
    scene = synthetic(g, o.seconds.value_or(6.0));
    rec = scene->rec;
    poses = scene->poses;
  } else {
    rec = load_audio(o.audio);
    poses = read_poses_csv(o.poses);
  }
  if (rec.samples.rows() != g.size()) {
    throw InputError(o.audio + " has " + std::to_string(rec.samples.rows()) + " channels but " +
                     o.array + " has " + std::to_string(g.size()) +
                     " mics: channel i must be mic i of the array file");
  }
  if (rec.sample_rate != kRate) {
    throw InputError(o.audio + " is at " + std::to_string(rec.sample_rate) +
                     " Hz; soundmap analyses 16000 Hz audio - resample it (e.g. `soundmap run "
                     "--resample`, or sox REC.wav -r 16000 OUT.wav)");
  }
  Eigen::Index n = rec.samples.cols();
  if (o.seconds && !o.synthetic) n = std::min<Eigen::Index>(n, static_cast<Eigen::Index>(*o.seconds * kRate));
  if (n < kFrame) {
    throw InputError("the audio is " + std::to_string(static_cast<double>(n) / kRate) +
                     " s long; one frame needs " + std::to_string(kFrame / double(kRate)) + " s");
  }
  const Eigen::Index frames = (n - kFrame) / kHop + 1;
  const double first = static_cast<double>(kFrame / 2) / kRate;
  const double last = static_cast<double>(kHop * (frames - 1) + kFrame / 2) / kRate;
  if (poses.first_time() > first + 1e-9 || poses.last_time() < last - 1e-9) {
    throw InputError(format("%s covers t = %.3f..%.3f s but the audio's frames need t = %.3f..%.3f s "
                            "(t counts from the first audio sample)",
                            o.poses.c_str(), poses.first_time(), poses.last_time(), first, last));
  }
  timing.load = ms_since(t0);

  t0 = Clock::now();
  int clips = 0;
  std::optional<PcmsModelSet> models;
  if (!o.models.empty()) {
    models = load_pcms_models(o.models);
  } else {
    library = o.synthetic ? scene->library : read_library(o.library);
    models = train_models(library);
    for (const LabelledClips& c : library) clips += static_cast<int>(c.signals.size());
  }
  timing.train = ms_since(t0);

  double chain_ms = 0.0;
  const Outputs out = run_chain(g, rec.samples.leftCols(n), poses, *models, chain_ms);
  t0 = Clock::now();
  write_outputs(out, o.out);
  timing.write = ms_since(t0);

  const double audio_s = static_cast<double>(n) / kRate;
  std::printf("map_recording: %d frames (%.2f s of %d-channel audio), %d detections (%d identified, "
              "%d in no stream), %d estimate rows (%d with a position)\n",
              out.frames, audio_s, g.size(), out.detections, out.identified, out.dropped,
              out.estimate_rows, out.position_rows);
  std::printf("final map (%zu sources; streams: %zu live, %zu ended):\n", out.final_map["sources"].size(),
              out.final_map["streams"].size(), out.final_map["history"].size());
  print_map(out.final_map);
  std::printf("timing (wall, one thread):\n");
  std::printf("  load (or synthesize) input  %9.1f ms\n", timing.load);
  if (o.models.empty())
    std::printf("  train PCMs (%2zu classes, %3d clean clips) %9.1f ms\n", models->models().size(), clips, timing.train);
  else
    std::printf("  load PCMs models (%2zu classes) %9.1f ms\n", models->models().size(), timing.train);
  const double f = std::max(out.frames, 1);
  std::printf("  write outputs               %9.1f ms\n", timing.write);
  std::printf("  audition chain              %9.1f ms  %7.3f ms/frame = %.1fx real time (%.2f s audio)\n",
              chain_ms, chain_ms / f, audio_s * 1e3 / std::max(chain_ms, 1e-9), audio_s);
  std::printf("wrote %s/{map.json,estimates.csv,observations.csv,poses.csv}\n", o.out.c_str());

  if (o.synthetic) {
    // The smoke check: the chain must have put a source on the map with a position.
    if (out.position_rows == 0) {
      std::fprintf(stderr, "map_recording: error: the synthetic scene produced no position estimate\n");
      return 1;
    }
    // ... and every synthetic source must be on it with its label, within 0.5 m.
    bool all_found = true;
    for (const auto& [label, p] : scene->truth) {
      double best = 1e300;
      std::string got;
      for (const char* part : {"sources", "streams", "history"})
        for (const auto& s : out.final_map[part])
          if (s["kind"] == "position") {
            const double d = std::hypot(s["x"].get<double>() - p.x(), s["y"].get<double>() - p.y());
            if (d < best) {
              best = d;
              got = s["label"].get<std::string>();
            }
          }
      const bool ok = best < 0.5 && got == label;
      all_found = all_found && ok;
      if (best < 1e300)
        std::printf("synthetic %-5s at (%.2f, %.2f): nearest mapped position %.0f mm away, labelled %s%s\n",
                    label.c_str(), p.x(), p.y(), 1e3 * best, got.c_str(), ok ? "" : "  <- FAIL");
      else
        std::printf("synthetic %-5s at (%.2f, %.2f): no mapped position  <- FAIL\n", label.c_str(), p.x(), p.y());
    }
    if (!all_found) {
      std::fprintf(stderr, "map_recording: error: a synthetic source is not mapped within 0.5 m "
                           "with its label\n");
      return 1;
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const Options o = parse_options(argc, argv);
    return run(o);
  } catch (const InputError& e) {
    std::fprintf(stderr, "map_recording: error: %s\n", e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "map_recording: error: %s\n", e.what());
    return 1;
  }
}
