#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "soundmap/array_io.hpp"
#include "soundmap/fbs.hpp"
#include "soundmap/frontend.hpp"
#include "soundmap/mlf.hpp"

using namespace soundmap;

namespace {
ArrayGeometry soundmap32() { return load_array_json(SOUNDMAP_DATA_DIR "/arrays/soundmap32.json"); }

double ang(double a, double b) { return std::abs(std::remainder(a - b, 360.0)); }

// Far-field sources with random (W-disjoint-ish: each bin belongs to one source) spectra.
Spectra scene(const Dsbf& d, const std::vector<double>& az, const std::vector<double>& gain_db,
              std::mt19937& rng) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  std::uniform_int_distribution<int> pick(0, static_cast<int>(az.size()) - 1);
  Spectra x = Spectra::Zero(d.mics(), d.bins());
  std::vector<Spectra> a;
  for (double v : az) a.push_back(d.point_source(v));
  for (int k = 0; k < d.bins(); ++k) {
    const int s = pick(rng);
    const float g = static_cast<float>(std::pow(10.0, gain_db[s] / 20.0));
    x.col(k) += a[s].col(k) * (g * std::complex<float>(n(rng), n(rng)));
    for (int m = 0; m < d.mics(); ++m) x(m, k) += 0.05f * std::complex<float>(n(rng), n(rng));
  }
  return x;
}
}  // namespace

TEST(MainLobeModel, PeaksAtItsDirectionWithNulls) {
  const Dsbf d(soundmap32());
  const MainLobeModel m(d);
  for (int b = 0; b < m.bands(); ++b) {
    EXPECT_NEAR(m.at(b, 90, 0), 1.0f, 1e-3f);
    EXPECT_LT(m.at(b, 90, 1), m.at(b, 90, 0));
    EXPECT_GT(m.null_right(b, 90), 2);
    EXPECT_GT(m.null_left(b, 90), 2);
    // Lobes narrow with frequency.
    if (b > 0) {
      EXPECT_LE(m.null_right(b, 90), m.null_right(b - 1, 90) + 1);
    }
  }
  EXPECT_NEAR(m.at(2, 10, 0.5), 0.5f * (m.at(2, 10, 0) + m.at(2, 10, 1)), 0.02f);
}

TEST(MainLobeFitter, FindsTwoSources10dBApart) {
  const FrontEnd fe(soundmap32());
  std::mt19937 rng(7);
  int found = 0;
  for (int trial = 0; trial < 10; ++trial) {
    const double a0 = 36.0 * trial + 3.3, a1 = a0 + 45.0;
    const Spectra x = scene(fe.dsbf(), {a0, a1}, {0.0, -10.0}, rng);
    const FrameResult r = fe.process_spectra(x);
    ASSERT_GE(r.detections.size(), 1u);
    EXPECT_LT(ang(r.detections[0].azimuth_deg, a0), 1.0);
    for (const Detection& d : r.detections) found += ang(d.azimuth_deg, a1) < 2.0;
    EXPECT_EQ(r.separated.rows(), static_cast<Eigen::Index>(r.detections.size()));
  }
  EXPECT_GE(found, 9);
}

TEST(MainLobeFitter, SubGridAccuracyAndResidual) {
  const FrontEnd fe(soundmap32());
  const Spectra x = fe.dsbf().point_source(123.37);
  const FrameResult r = fe.process_spectra(x);
  ASSERT_EQ(r.detections.size(), 1u);
  EXPECT_NEAR(r.detections[0].azimuth_deg, 123.37, 0.05);
  EXPECT_LT(r.detections[0].fit_residual, 0.01);
  EXPECT_NEAR(r.detections[0].power, 1.0, 0.01);  // unit source: unit DSBF output power
}

TEST(MainLobeFitter, RejectsMergedPeakOfCloseSources) {
  // Two equal sources 20 deg apart (1.5 x the 3 kHz main-lobe width) merge into one peak at low
  // frequencies that does not fit the main lobe at high ones: not reported as a point source.
  const FrontEnd fe(soundmap32());
  std::mt19937 rng(9);
  int merged = 0;
  for (int trial = 0; trial < 10; ++trial) {
    const double a0 = 30.0 * trial, a1 = a0 + 20.0;
    const FrameResult r = fe.process_spectra(scene(fe.dsbf(), {a0, a1}, {0.0, 0.0}, rng));
    for (const Detection& d : r.detections) {
      merged += ang(d.azimuth_deg, a0 + 10.0) < 6.0 && ang(d.azimuth_deg, a0) > 4.0 &&
                ang(d.azimuth_deg, a1) > 4.0;
    }
  }
  EXPECT_LE(merged, 1);
}

TEST(FrequencyBandSelector, EachBinGoesToTheStrongest) {
  Eigen::MatrixXcf e(2, 4);
  e << 1.0f, 0.1f, std::complex<float>(0, 3), 0.0f,  //
      0.5f, 0.2f, 1.0f, 0.0f;
  const Separation s = FrequencyBandSelector::select(e);
  EXPECT_EQ(s.owner[0], 0);
  EXPECT_EQ(s.owner[1], 1);
  EXPECT_EQ(s.owner[2], 0);
  EXPECT_EQ(s.owner[3], -1);
  EXPECT_EQ(s.separated(1, 0), std::complex<float>(0.0f));
  EXPECT_EQ(s.separated(0, 2), std::complex<float>(0, 3));
}
