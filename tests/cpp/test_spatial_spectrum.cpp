// The spatial-spectrum seam (spatial_spectrum.hpp): every registered method passes one contract,
// alone and through the front-end (MLF on its spectrum, FBS after it).
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>

#include "soundmap/array_io.hpp"
#include "soundmap/frontend.hpp"
#include "soundmap/spatial_spectrum.hpp"

using namespace soundmap;

namespace {
ArrayGeometry soundmap32() { return load_array_json(SOUNDMAP_DATA_DIR "/arrays/soundmap32.json"); }

double ang_diff(double a, double b) { return std::abs(std::remainder(a - b, 360.0)); }

// Far-field sources with random (non-flat) spectra, at relative levels (dB), plus white noise.
Spectra scene(const Dsbf& d, const std::vector<std::pair<double, double>>& sources, float noise,
              std::mt19937& rng) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  Spectra x = Spectra::Zero(d.mics(), d.bins());
  for (const auto& [az, db] : sources) {
    const Spectra a = d.point_source(az);
    const float g = std::pow(10.0f, static_cast<float>(db) / 20.0f);
    for (int k = 0; k < d.bins(); ++k) x.col(k) += a.col(k) * (g * std::complex<float>(n(rng), n(rng)));
  }
  for (int k = 0; k < d.bins(); ++k)
    for (int m = 0; m < d.mics(); ++m) x(m, k) += noise * std::complex<float>(n(rng), n(rng));
  return x;
}

int argmax(const Eigen::VectorXf& v) {
  Eigen::Index i;
  v.maxCoeff(&i);
  return static_cast<int>(i);
}
}  // namespace

TEST(SpatialSpectrumRegistry, NamesTheKnownMethods) {
  const auto names = spatial_spectrum_methods();
  ASSERT_GE(names.size(), 2u);
  EXPECT_EQ(names.front(), "dsbf");
  for (const auto& n : names) EXPECT_EQ(spatial_spectrum_method(n).name(), n);
  try {
    spatial_spectrum_method("music");
    FAIL() << "an unknown method must throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("srp-phat"), std::string::npos) << e.what();
  }
}

class SpatialSpectrumContract : public ::testing::TestWithParam<std::string> {};

TEST_P(SpatialSpectrumContract, LonePointSourcePeaksAtItsDirectionWithUnitHeight) {
  const Dsbf d(soundmap32());
  const auto& method = spatial_spectrum_method(GetParam());
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0.0, 360.0);
  SpatialSpectrum s;
  for (int trial = 0; trial < 8; ++trial) {
    const double az = u(rng);
    method.compute(d, scene(d, {{az, 0.0}}, 0.0f, rng), s);
    ASSERT_EQ(s.band_power.rows(), d.bands());
    ASSERT_EQ(s.band_power.cols(), d.directions());
    ASSERT_EQ(s.power.size(), d.directions());
    EXPECT_TRUE(s.power.allFinite());
    // On the grid: the nearest direction; every band agrees; the total is the band-weighted mean.
    EXPECT_LE(ang_diff(s.azimuths_deg[argmax(s.power)], az), 0.5 * 1.0 + 1e-6) << GetParam() << " az " << az;
    for (int b = 0; b < d.bands(); ++b)
      EXPECT_LE(ang_diff(s.azimuths_deg[argmax(s.band_power.row(b).transpose())], az), 1.0) << "band " << b;
    const Eigen::VectorXf mean = (d.band_weights().transpose() * s.band_power).transpose();
    EXPECT_LT((mean - s.power).cwiseAbs().maxCoeff(), 1e-4f * s.power.maxCoeff());
    EXPECT_NEAR(s.power.maxCoeff(), 1.0f, 0.02f) << GetParam();
  }
}

TEST_P(SpatialSpectrumContract, FrontEndDetectsTwoSourcesInNoise) {
  FrontEndParams p;
  p.spatial_spectrum = GetParam();
  FrontEnd fe(soundmap32(), p);
  EXPECT_EQ(fe.spatial_spectrum().name(), GetParam());
  std::mt19937 rng(9);
  int found = 0, spurious = 0, frames = 0;
  for (int trial = 0; trial < 12; ++trial, ++frames) {
    const double a = 360.0 * trial / 12.0 + 3.3, b = a + 75.0;
    const auto r = fe.process_spectra(scene(fe.dsbf(), {{a, 0.0}, {b, -3.0}}, 0.15f, rng));
    for (const auto& det : r.detections) {
      const bool hit = ang_diff(det.azimuth_deg, a) < 2.0 || ang_diff(det.azimuth_deg, b) < 2.0;
      found += hit;
      spurious += !hit;
    }
    EXPECT_EQ(r.separated.rows(), static_cast<Eigen::Index>(r.detections.size()));
  }
  std::printf("%s: %d of %d source-frames found, %d spurious\n", GetParam().c_str(), found, 2 * frames, spurious);
  EXPECT_GE(found, 2 * frames - 1);
  EXPECT_LE(spurious, 1);
}

INSTANTIATE_TEST_SUITE_P(Registered, SpatialSpectrumContract, ::testing::ValuesIn(spatial_spectrum_methods()),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (auto& ch : n)
                             if (ch == '-') ch = '_';
                           return n;
                         });

// frontend.spectrum_frames: MLF fits the mean spectrum of the last N frames of the stream, a
// stream's first frames average what there is, reset() forgets, and N = 1 is each frame alone.
TEST(FrontEndSpectrumFrames, MeanOfTheLastFramesOfTheStream) {
  FrontEndParams one, three;
  three.spectrum_frames = 3;
  FrontEnd alone(soundmap32(), one), averaged(soundmap32(), three);
  std::mt19937 rng(21);
  std::vector<Spectra> xs;
  for (int i = 0; i < 6; ++i) xs.push_back(scene(alone.dsbf(), {{40.0 + 20.0 * i, 0.0}}, 0.1f, rng));
  std::vector<BandPower> raw;
  for (const Spectra& x : xs) raw.push_back(alone.process_spectra(x).spectrum.band_power);
  for (int pass = 0; pass < 2; ++pass) {
    for (int i = 0; i < 6; ++i) {
      const FrameResult r = averaged.process_spectra(xs[i]);
      BandPower want = BandPower::Zero(raw[i].rows(), raw[i].cols());
      const int first = std::max(0, i - 2);
      for (int j = first; j <= i; ++j) want += raw[j];
      want /= static_cast<float>(i - first + 1);
      EXPECT_LT((r.spectrum.band_power - want).cwiseAbs().maxCoeff(), 1e-5f * want.maxCoeff())
          << "frame " << i << " pass " << pass;
      const Eigen::VectorXf total = (averaged.dsbf().band_weights().transpose() * want).transpose();
      EXPECT_LT((r.spectrum.power - total).cwiseAbs().maxCoeff(), 1e-5f * total.maxCoeff());
    }
    averaged.reset();  // the second pass must start from nothing again
  }
  FrontEndParams bad;
  bad.spectrum_frames = 0;
  EXPECT_THROW(FrontEnd(soundmap32(), bad), std::invalid_argument);
}

// turned(): the stored spectra rotate with the array, so a world-fixed source seen while the
// array turns averages to its current direction, not to where it was over the last frames.
TEST(FrontEndSpectrumFrames, TurnedKeepsTheMeanInWorldDirections) {
  FrontEndParams p;
  p.spectrum_frames = 4;
  FrontEnd still(soundmap32(), p), turning(soundmap32(), p);
  std::mt19937 rng(4);
  const double world = 100.0, rate = 3.0;  // deg per frame (about 94 deg/s at hop 32 ms)
  double lag_still = 0.0, lag_turning = 0.0;
  for (int i = 0; i < 8; ++i) {
    const double az = world - rate * i;  // the source in the array's frame
    const Spectra x = scene(still.dsbf(), {{az, 0.0}}, 0.02f, rng);
    if (i > 0) turning.turned(rate * M_PI / 180.0);
    const FrameResult a = still.process_spectra(x), b = turning.process_spectra(x);
    if (i < 4) continue;  // once the mean spans 4 frames
    ASSERT_FALSE(b.detections.empty());
    ASSERT_FALSE(a.detections.empty());
    lag_turning = std::max(lag_turning, ang_diff(b.detections[0].azimuth_deg, az));
    lag_still = std::max(lag_still, ang_diff(a.detections[0].azimuth_deg, az));
  }
  EXPECT_LT(lag_turning, 0.5);
  EXPECT_GT(lag_still, 3.0);  // unturned, the mean trails by ~1.5 frames of the turn
  // turned() before any frame, or with spectrum_frames 1, changes nothing.
  FrontEnd single(soundmap32());
  single.turned(1.0);
  const Spectra x = scene(single.dsbf(), {{30.0, 0.0}}, 0.02f, rng);
  const FrameResult r1 = single.process_spectra(x);
  FrontEnd fresh(soundmap32());
  EXPECT_EQ((r1.spectrum.band_power - fresh.process_spectra(x).spectrum.band_power).cwiseAbs().maxCoeff(), 0.0f);
}
