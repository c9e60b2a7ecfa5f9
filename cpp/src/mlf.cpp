#include "soundmap/mlf.hpp"

#include "soundmap/background.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace soundmap {

namespace {
int wrap(int i, int n) { return ((i % n) + n) % n; }
}  // namespace

MainLobeModel::MainLobeModel(const Dsbf& dsbf) : bands_(dsbf.bands()), dirs_(dsbf.directions()) {
  rel_.resize(static_cast<Eigen::Index>(bands_) * dirs_, dirs_);
  null_left_.resize(bands_, dirs_);
  null_right_.resize(bands_, dirs_);
  SpatialSpectrum sp;
  for (int s = 0; s < dirs_; ++s) {
    // The model is the DSBF's own output for a unit point source at this direction.
    dsbf.spectrum(dsbf.point_source(dsbf.azimuths_deg()[s]), sp);
    for (int b = 0; b < bands_; ++b) {
      auto row = rel_.row(static_cast<Eigen::Index>(b) * dirs_ + s);
      for (int o = 0; o < dirs_; ++o) row[o] = sp.band_power(b, (s + o) % dirs_);
      int r = 1;
      while (r < dirs_ / 2 && row[r] < row[r - 1]) ++r;
      null_right_(b, s) = r - 1;
      int l = 1;
      while (l < dirs_ / 2 && row[wrap(-l, dirs_)] < row[wrap(-l + 1, dirs_)]) ++l;
      null_left_(b, s) = l - 1;
    }
  }
}

float MainLobeModel::at(int b, int s, int o) const {
  return rel_(static_cast<Eigen::Index>(b) * dirs_ + s, wrap(o, dirs_));
}

float MainLobeModel::at(int b, int s, double x) const {
  const double f = std::floor(x);
  const int i = static_cast<int>(f);
  const float t = static_cast<float>(x - f);
  const float p0 = at(b, s, i - 1), p1 = at(b, s, i), p2 = at(b, s, i + 1), p3 = at(b, s, i + 2);
  // Catmull-Rom: exact for the lobe's smooth shape at 1-degree sampling to ~1e-3.
  return p1 + 0.5f * t * (p2 - p0 + t * (2.0f * p0 - 5.0f * p1 + 4.0f * p2 - p3 +
                                         t * (3.0f * (p1 - p2) + p3 - p0)));
}

struct MainLobeFitter::Fit {
  Eigen::VectorXf amplitude;  // per band: lobe peak height A_b
  double residual = 1.0;      // peak-weighted mean of 1 - R^2 over bands
  double height = 0.0;        // sum_b w_b A_b: the fitted peak of SpatialSpectrum::power
  double background = 0.0;    // sum_b w_b c_b: the fitted level under the peak
};

MainLobeFitter::MainLobeFitter(const Dsbf& dsbf, const MlfParams& params)
    : model_(dsbf),
      band_weights_(dsbf.band_weights()),
      step_(dsbf.params().azimuth_step_deg),
      params_(params) {
  if (params.max_sources < 1) throw std::invalid_argument("MLF: max_sources must be >= 1");
  if (!(params.max_fit_residual > 0)) throw std::invalid_argument("MLF: max_fit_residual > 0");
}

struct MainLobeFitter::Window {
  int lo = 0, hi = 0;       // offsets of the window (grid steps)
  std::vector<float> lobe;  // model at offsets lo - 4 .. hi + 4 (room for shift + cubic)
  std::vector<float> data;  // residual spectrum at offsets lo .. hi
};

std::vector<MainLobeFitter::Window> MainLobeFitter::windows(const BandMatrix& residual,
                                                            int s) const {
  const int B = model_.bands(), D = model_.directions();
  const int cap = std::max(1, static_cast<int>(std::lround(params_.max_window_deg / step_)));
  std::vector<Window> out(B);
  for (int b = 0; b < B; ++b) {
    Window& w = out[b];
    w.lo = -std::min(cap, std::max(1, model_.null_left(b, s)));
    w.hi = std::min(cap, std::max(1, model_.null_right(b, s)));
    // model_.at(b, s, o) read from its row in place; both sized once (no push_back growth)
    const float* row = model_.row(b, s);
    w.lobe.resize(static_cast<size_t>(w.hi - w.lo + 9));
    for (int o = w.lo - 4; o <= w.hi + 4; ++o) w.lobe[static_cast<size_t>(o - w.lo + 4)] = row[wrap(o, D)];
    w.data.resize(static_cast<size_t>(w.hi - w.lo + 1));
    for (int o = w.lo; o <= w.hi; ++o) w.data[static_cast<size_t>(o - w.lo)] = residual(b, wrap(s + o, D));
  }
  return out;
}

MainLobeFitter::Fit MainLobeFitter::fit_at(const std::vector<Window>& win, double delta) const {
  const int B = model_.bands();
  Fit f;
  f.amplitude.setZero(B);
  double wsum = 0.0, rsum = 0.0;
  // The lobe of a source at s + delta, sampled at offset o, is the model at o - delta:
  // Catmull-Rom between grid samples with a constant fractional part.
  const double fl = std::floor(-delta);
  const int shift = static_cast<int>(fl);
  const double t = -delta - fl;
  const double c0 = t * ((2 - t) * t - 1) / 2, c1 = (t * t * (3 * t - 5) + 2) / 2;
  const double c2 = t * ((4 - 3 * t) * t + 1) / 2, c3 = (t - 1) * t * t / 2;
  for (int b = 0; b < B; ++b) {
    const Window& w = win[b];
    // Least squares of residual ~ A * lobe + c over the window (2 x 2 normal equations).
    double n = 0, sm = 0, sr = 0, smm = 0, smr = 0, srr = 0;
    for (int o = w.lo; o <= w.hi; ++o) {
      const int i = o + shift - w.lo + 4;  // index of the model sample at floor(o - delta)
      const int ic = std::clamp(i, 1, static_cast<int>(w.lobe.size()) - 3);
      const double m = c0 * w.lobe[ic - 1] + c1 * w.lobe[ic] + c2 * w.lobe[ic + 1] +
                       c3 * w.lobe[ic + 2];
      const double r = w.data[o - w.lo];
      n += 1;
      sm += m;
      sr += r;
      smm += m * m;
      smr += m * r;
      srr += r * r;
    }
    const double det = n * smm - sm * sm;
    double a = det > 1e-20 ? (n * smr - sm * sr) / det : 0.0;
    if (a < 0) a = 0;
    const double c = (sr - a * sm) / n;
    const double sse = srr - 2 * a * smr - 2 * c * sr + a * a * smm + 2 * a * c * sm + c * c * n;
    const double sst = srr - sr * sr / n;
    const double r2 = sst > 1e-20 ? std::clamp(sse / sst, 0.0, 1.0) : 1.0;
    f.amplitude[b] = static_cast<float>(a);
    f.background += band_weights_[b] * c;
    const double wgt = band_weights_[b] * a;
    wsum += wgt;
    rsum += wgt * r2;
  }
  f.height = f.amplitude.dot(band_weights_);
  f.residual = wsum > 0 ? rsum / wsum : 1.0;
  return f;
}

struct MainLobeFitter::Candidate {
  int index = 0;       // grid direction of the peak
  double delta = 0.0;  // sub-grid offset (grid steps)
  Fit fit;
  BandMatrix lobes;  // its fitted pattern, bands x directions
};

std::vector<Detection> MainLobeFitter::fit(const SpatialSpectrum& spectrum,
                                           const Eigen::VectorXf& floor) const {
  return run(spectrum, floor, nullptr);
}

std::vector<MlfCandidate> MainLobeFitter::explain(const SpatialSpectrum& spectrum,
                                                  const Eigen::VectorXf& floor) const {
  std::vector<MlfCandidate> trace;
  run(spectrum, floor, &trace);
  return trace;
}

std::vector<Detection> MainLobeFitter::run(const SpatialSpectrum& spectrum,
                                           const Eigen::VectorXf& floor,
                                           std::vector<MlfCandidate>* trace) const {
  const int B = model_.bands(), D = model_.directions();
  if (spectrum.band_power.rows() != B || spectrum.band_power.cols() != D) {
    throw std::invalid_argument("MLF: spectrum does not match the model's bands x directions");
  }
  if (floor.size() != 0 && floor.size() != B) {
    throw std::invalid_argument("MLF: the background level has one value per band");
  }
  // The level a detection must stand out of: the background (diffuse field + noise) in the
  // units of the combined spectrum, whose peaks and fitted heights are bin-weighted sums too.
  const double background_level =
      (floor.size() == B ? floor : BackgroundSpectrum::frame_level(spectrum, 0.5))
          .cast<double>()
          .dot(band_weights_.cast<double>());
  const double floor_height = params_.min_peak_to_floor * background_level;
  BandMatrix residual = spectrum.band_power;
  std::vector<char> masked(D, 0);
  std::vector<Detection> out;
  Eigen::VectorXf combined = residual.transpose() * band_weights_;
  // Pass 1 searches down to the deeper of the two floors; pass 2 applies the two-tier test.
  const double floor_ratio =
      std::pow(10.0, -std::max(params_.power_floor_db, params_.weak_floor_db) / 10.0);
  const double strong_ratio = std::pow(10.0, -params_.power_floor_db / 10.0);
  const int sep = static_cast<int>(std::lround(params_.min_separation_deg / step_));
  double reference = 0.0;
  std::vector<float> scratch;
  // Pass 1 accepts lobes with a lenient misfit: a true source next to another one is deformed
  // by its neighbour's lobe until that neighbour is found and subtracted too.
  const double lenient = std::min(1.0, 2.0 * params_.max_fit_residual);
  std::vector<Candidate> found;
  std::vector<size_t> found_trace;  // found[i]'s entry of *trace
  auto note = [&](int index, double delta, const Fit& f, const char* outcome) {
    if (trace == nullptr) return;
    MlfCandidate t;
    t.azimuth_deg = std::fmod(std::fmod((index + delta) * step_, 360.0) + 360.0, 360.0);
    t.height = f.height;
    t.residual = f.residual;
    t.outcome = outcome;
    trace->push_back(t);
  };

  auto mask = [&](int centre, int half) {
    for (int o = -half; o <= half; ++o) masked[wrap(centre + o, D)] = 1;
  };

  for (int cand = 0; cand < params_.max_candidates; ++cand) {
    if (static_cast<int>(found.size()) >= params_.max_sources) break;
    // Highest unmasked local maximum of the (residual) spatial spectrum.
    int best = -1;
    for (int i = 0; i < D; ++i) {
      if (masked[i]) continue;
      const float v = combined[i];
      if (v < combined[wrap(i - 1, D)] || v < combined[wrap(i + 1, D)]) continue;
      if (best < 0 || v > combined[best]) best = i;
    }
    if (best < 0) break;
    // Peaks are visited strongest first: once one no longer rises above the background, none
    // will (its fitted height is at most the peak).
    if (combined[best] < floor_height) {
      note(best, 0.0, Fit{}, "stop_floor");
      break;
    }

    // Cheap floor test before fitting: the peak over the spectrum's median (its background).
    if (reference > 0.0) {
      scratch.assign(combined.data(), combined.data() + D);
      std::nth_element(scratch.begin(), scratch.begin() + D / 2, scratch.end());
      if (combined[best] - scratch[D / 2] < floor_ratio * reference) {
        note(best, 0.0, Fit{}, "stop_floor");
        break;
      }
    }

    // Sub-grid position: coarse scan of delta in [-1.5, 1.5] steps (a neighbour's lobe can
    // pull the grid maximum off by a step).
    const std::vector<Window> win = windows(residual, best);
    double delta = 0.0, best_res = 2.0;
    for (int j = -3; j <= 3; ++j) {
      const double r = fit_at(win, 0.5 * j).residual;
      if (r < best_res) {
        best_res = r;
        delta = 0.5 * j;
      }
    }
    // (Pass 2 refines delta to 0.05 steps; here the 0.5 grid is enough to subtract it.)
    const Fit f = fit_at(win, delta);

    if (reference == 0.0) reference = f.height;
    if (f.height <= 0.0 || f.height < floor_ratio * reference) {
      if (f.height <= 0.0) {
        note(best, delta, f, "zero");
        mask(best, sep);
        continue;
      }
      note(best, delta, f, "stop_floor");
      break;  // everything left is below the power floor
    }
    if (f.height < floor_height) {
      note(best, delta, f, "floor");
      mask(best, sep);
      continue;
    }
    if (f.residual >= lenient) {
      // A deformed peak (reflection, merged sources): not a point source; look elsewhere.
      note(best, delta, f, "deformed");
      int half = 1;
      for (int b = 0; b < B; ++b) half = std::max(half, model_.null_right(b, best) / 3);
      mask(best, std::min(half, std::max(1, sep / 2)));
      continue;
    }
    Candidate c{best, delta, f, pattern(best, delta, f.amplitude)};
    note(best, delta, f, "detected");
    if (trace != nullptr) found_trace.push_back(trace->size() - 1);
    residual -= c.lobes;
    found.push_back(std::move(c));
    combined = residual.transpose() * band_weights_;
    mask(best, sep);
  }

  // Pass 2: refit every candidate alone, on the spectrum minus all the other fitted lobes; only
  // shapes that then match the main-lobe model are point sources (paper III-A: deformed peaks
  // from reflections or two merged sources are rejected).
  std::vector<Fit> fits;
  std::vector<double> deltas;
  double top = 0.0;
  for (size_t i = 0; i < found.size(); ++i) {
    const Candidate& c = found[i];
    const BandMatrix alone = residual + c.lobes;
    const std::vector<Window> win = windows(alone, c.index);
    double delta = c.delta, best_res = fit_at(win, delta).residual;
    for (double step : {0.2, 0.1, 0.05}) {
      for (double d : {delta - step, delta + step}) {
        const double r = fit_at(win, d).residual;
        if (r < best_res) {
          best_res = r;
          delta = d;
        }
      }
    }
    fits.push_back(fit_at(win, delta));
    deltas.push_back(delta);
    if (fits.back().residual < params_.max_fit_residual &&
        fits.back().height >= floor_height &&
        fits.back().height >= params_.min_peak_to_background * fits.back().background) {
      top = std::max(top, fits.back().height);
    }
  }
  for (size_t i = 0; i < found.size(); ++i) {
    const Fit& f = fits[i];
    MlfCandidate* t = trace != nullptr ? &(*trace)[found_trace[i]] : nullptr;
    if (t != nullptr) {
      t->refit_height = f.height;
      t->refit_residual = f.residual;
      t->background = f.background;
    }
    auto drop = [&](const char* why) {
      if (t != nullptr) t->outcome = why;
    };
    if (f.residual >= params_.max_fit_residual || f.height <= 0.0) {
      drop("misfit");
      continue;
    }
    // The acceptance test against the background (issue #15): refitted alone, the lobe must
    // still rise above the diffuse field and noise floor.
    if (f.height < floor_height) {
      drop("floor");
      continue;
    }
    // Diffuse reverberation raises the background under every lobe; a wall reflection's lobe
    // barely rises above it, a direct sound does (measured: median 7x vs 1.7x, whitened).
    if (f.height < params_.min_peak_to_background * f.background) {
      drop("background");
      continue;
    }
    // Two tiers: a peak more than power_floor_db below the strongest is kept only if its
    // shape is a clean main lobe (weak_max_fit_residual) and it is above weak_floor_db.
    if (f.height < strong_ratio * top &&
        (f.residual >= params_.weak_max_fit_residual || f.height < floor_ratio * top)) {
      drop("weak_tier");
      continue;
    }
    const Candidate& c = found[i];
    const double delta = deltas[i];
    Detection d;
    double az = (c.index + delta) * step_;
    az = std::fmod(std::fmod(az, 360.0) + 360.0, 360.0);
    d.azimuth_deg = az;
    d.peak = f.height;
    d.power = f.height;
    d.fit_residual = f.residual;
    d.background = f.background;
    out.push_back(d);
  }
  std::stable_sort(out.begin(), out.end(),
                   [](const Detection& a, const Detection& b) { return a.peak > b.peak; });
  return out;
}

MainLobeFitter::BandMatrix MainLobeFitter::pattern(int best, double delta,
                                                   const Eigen::VectorXf& amplitude) const {
  // The source's whole pattern (main lobe and side-lobes) in every band: the model row shifted
  // by delta (Catmull-Rom with one fractional part), indices wrapped by hand.
  const int B = model_.bands(), D = model_.directions();
  BandMatrix out = BandMatrix::Zero(B, D);
  const double fl = std::floor(-delta);
  const int shift = static_cast<int>(fl);
  const float t = static_cast<float>(-delta - fl);
  const float c0 = t * ((2 - t) * t - 1) / 2, c1 = (t * t * (3 * t - 5) + 2) / 2;
  const float c2 = t * ((4 - 3 * t) * t + 1) / 2, c3 = (t - 1) * t * t / 2;
  for (int b = 0; b < B; ++b) {
    const float a = amplitude[b];
    if (a == 0.0f) continue;
    const float* row = model_.row(b, best);
    int j = wrap(shift - 1, D);  // model index of the first cubic tap for offset 0
    int d = best;                // direction of offset 0
    for (int o = 0; o < D; ++o) {
      const int j1 = j + 1 < D ? j + 1 : j + 1 - D, j2 = j1 + 1 < D ? j1 + 1 : j1 + 1 - D;
      const int j3 = j2 + 1 < D ? j2 + 1 : j2 + 1 - D;
      out(b, d) = a * (c0 * row[j] + c1 * row[j1] + c2 * row[j2] + c3 * row[j3]);
      j = j1;
      d = d + 1 < D ? d + 1 : 0;
    }
  }
  return out;
}

}  // namespace soundmap
