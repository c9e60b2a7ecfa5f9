// Localizes and separates the sound sources of a multichannel WAV with the array front-end
// (paper III-A: DSBF -> MLF -> FBS), printing one CSV row per detection
// (t,azimuth_deg,power,fit_residual) and, on stderr, the time per frame of each stage.
// Usage: localize_wav ARRAY.json REC.wav [OUT.csv]
//        localize_wav ARRAY.json --synthetic   (a built-in two-source test signal)
#include <cmath>
#include <cstdio>
#include <ctime>
#include <exception>
#include <random>
#include <string>

#include "soundmap/array_io.hpp"
#include "soundmap/constants.hpp"
#include "soundmap/frontend.hpp"

using namespace soundmap;

namespace {
// Two far-field harmonic sources (azimuth 40 and 160 deg) with white noise: exact plane-wave
// delays applied in the frequency domain of each frame's spectra would bypass the STFT, so the
// signals are synthesized in time with fractional delays by sinc interpolation-free harmonics.
Recording synthetic(const ArrayGeometry& g) {
  Recording r;
  r.sample_rate = 16000;
  const int n = 16000;
  r.samples.setZero(g.size(), n);
  const Eigen::Vector3d c = g.centre();
  std::mt19937 rng(1);
  std::normal_distribution<float> noise(0.0f, 0.05f);
  const double az[2] = {40.0, 160.0}, f0[2] = {180.0, 237.0};
  for (int s = 0; s < 2; ++s) {
    const Eigen::Vector3d u(std::cos(az[s] * kPi / 180), std::sin(az[s] * kPi / 180), 0.0);
    for (int m = 0; m < g.size(); ++m) {
      const double tau = (g.mics().col(m) - c).dot(u) / kSpeedOfSound;
      for (int i = 0; i < n; ++i) {
        const double t = i / 16000.0 + tau;
        double v = 0.0;
        for (int h = 1; h * f0[s] < 4000.0; ++h) v += std::sin(kTwoPi * h * f0[s] * t + h) / h;
        r.samples(m, i) += static_cast<float>(0.2 * v);
      }
    }
  }
  for (int m = 0; m < g.size(); ++m)
    for (int i = 0; i < n; ++i) r.samples(m, i) += noise(rng);
  return r;
}

double cpu_ms() { return 1e3 * static_cast<double>(std::clock()) / CLOCKS_PER_SEC; }
}  // namespace

int main(int argc, char** argv) {
  if (argc < 3 || argc > 4) {
    std::fprintf(stderr, "usage: %s ARRAY.json (REC.wav | --synthetic) [OUT.csv]\n", argv[0]);
    return 2;
  }
  try {
    const ArrayGeometry g = load_array_json(argv[1]);
    const std::string src = argv[2];
    const Recording rec = src == "--synthetic" ? synthetic(g) : load_audio(src);
    if (rec.samples.rows() != g.size()) {
      throw std::runtime_error("audio has " + std::to_string(rec.samples.rows()) +
                               " channels but the array has " + std::to_string(g.size()) +
                               " mics");
    }
    if (rec.sample_rate != 16000) {
      throw std::runtime_error("audio is at " + std::to_string(rec.sample_rate) +
                               " Hz; resample to 16000 Hz (the Python CLI does it for you)");
    }
    FrontEnd fe(g);
    const int n = fe.params().stft.frame_length, hop = fe.params().stft.hop_length;
    if (rec.samples.cols() < n) throw std::runtime_error("audio is shorter than one frame");
    FILE* out = stdout;
    if (argc == 4) {
      out = std::fopen(argv[3], "w");
      if (!out) throw std::runtime_error(std::string("cannot write ") + argv[3]);
    }
    std::fprintf(out, "t,azimuth_deg,power,fit_residual\n");
    const Eigen::Index frames = (rec.samples.cols() - n) / hop + 1;
    double t_stft = 0, t_dsbf = 0, t_mlf = 0, t_fbs = 0;
    Spectra x;
    SpatialSpectrum sp;
    const FrequencyBandSelector fbs(fe.dsbf());
    size_t count = 0;
    for (Eigen::Index i = 0; i < frames; ++i) {
      double t0 = cpu_ms();
      fe.stft().forward(rec.samples.middleCols(i * hop, n), x);
      double t1 = cpu_ms();
      fe.dsbf().spectrum(x, sp);
      double t2 = cpu_ms();
      const std::vector<Detection> det = fe.mlf().fit(sp);
      double t3 = cpu_ms();
      const Separation s = fbs.separate(x, det);
      double t4 = cpu_ms();
      t_stft += t1 - t0;
      t_dsbf += t2 - t1;
      t_mlf += t3 - t2;
      t_fbs += t4 - t3;
      // The rows come from the same FrontEnd path the Python API uses.
      const FrameResult r = fe.process_spectra(x, static_cast<double>(i * hop + n / 2) / 16000.0);
      for (const Detection& d : r.detections) {
        std::fprintf(out, "%.3f,%.2f,%.6g,%.4f\n", r.t, d.azimuth_deg, d.power, d.fit_residual);
        ++count;
      }
      (void)s;
    }
    if (out != stdout) std::fclose(out);
    const double per = (t_dsbf + t_mlf + t_fbs) / frames;
    std::fprintf(stderr,
                 "%lld frames, %zu detections; CPU ms per frame: STFT %.3f, DSBF %.3f, MLF %.3f, "
                 "FBS %.3f; DSBF+MLF+FBS %.3f ms = %.0fx real time (hop 32 ms)\n",
                 static_cast<long long>(frames), count, t_stft / frames, t_dsbf / frames,
                 t_mlf / frames, t_fbs / frames, per, 32.0 / per);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
