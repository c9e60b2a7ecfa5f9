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
  FrontEnd fe(soundmap32());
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
  FrontEnd fe(soundmap32());
  const Spectra x = fe.dsbf().point_source(123.37);
  const FrameResult r = fe.process_spectra(x);
  ASSERT_EQ(r.detections.size(), 1u);
  EXPECT_NEAR(r.detections[0].azimuth_deg, 123.37, 0.05);
  EXPECT_LT(r.detections[0].fit_residual, 0.01);
  EXPECT_NEAR(r.detections[0].power, 1.0, 0.01);  // unit source: unit DSBF output power
  // explain() is the same computation, peak by peak: the source, then nothing above the floor.
  const std::vector<MlfCandidate> why = fe.mlf().explain(r.spectrum, r.background);
  ASSERT_GE(why.size(), 1u);
  EXPECT_EQ(why[0].outcome, "detected");
  EXPECT_NEAR(why[0].azimuth_deg, 123.37, 0.6);  // pass-1 position (half-step scan)
  for (size_t i = 1; i < why.size(); ++i) EXPECT_NE(why[i].outcome, "detected");
}

TEST(MainLobeFitter, RejectsMergedPeakOfCloseSources) {
  // Two equal sources 20 deg apart (1.5 x the 3 kHz main-lobe width) merge into one peak at low
  // frequencies that does not fit the main lobe at high ones: not reported as a point source.
  FrontEnd fe(soundmap32());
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

// Two far-field sources sounding in every bin together (not W-disjoint: whitening then keeps
// their power ratio), the second `gain_db` below the first, in white sensor noise.
Spectra overlapping(const Dsbf& d, double a0, double a1, double gain_db, std::mt19937& rng) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  const Spectra p0 = d.point_source(a0), p1 = d.point_source(a1);
  const float g = static_cast<float>(std::pow(10.0, gain_db / 20.0));
  Spectra x = Spectra::Zero(d.mics(), d.bins());
  for (int k = 0; k < d.bins(); ++k) {
    x.col(k) = p0.col(k) * std::complex<float>(n(rng), n(rng)) +
               p1.col(k) * (g * std::complex<float>(n(rng), n(rng)));
    for (int m = 0; m < d.mics(); ++m) x(m, k) += 0.02f * std::complex<float>(n(rng), n(rng));
  }
  return x;
}

int weak_found(FrontEnd& fe, double gain_db, int* spurious) {
  std::mt19937 rng(11);
  int weak = 0;
  for (int trial = 0; trial < 10; ++trial) {
    fe.reset();
    const double a0 = 36.0 * trial + 7.1, a1 = a0 + 60.0;
    const FrameResult r = fe.process_spectra(overlapping(fe.dsbf(), a0, a1, gain_db, rng));
    EXPECT_EQ(r.background.size(), fe.dsbf().bands());
    for (const Detection& d : r.detections) {
      weak += ang(d.azimuth_deg, a1) < 2.0;
      *spurious += ang(d.azimuth_deg, a0) > 5.0 && ang(d.azimuth_deg, a1) > 5.0;
    }
  }
  return weak;
}

// The background preset (python/soundmap/data/presets/background-detection.toml).
FrontEndParams background_preset() {
  FrontEndParams p;
  p.mlf.min_peak_to_floor = 1.2;
  p.mlf.power_floor_db = p.mlf.weak_floor_db = 30.0;
  p.mlf.min_peak_to_background = 1.3;
  return p;
}

TEST(MainLobeFitter, WeakSourceFoundAgainstTheBackgroundNotTheStrongest) {
  // A source 12 dB below its neighbour: the default power floor (7 dB below the strongest
  // detection) drops it; against the background it is a clean lobe above the floor.
  FrontEnd fe(soundmap32(), background_preset());
  int spurious = 0;
  EXPECT_GE(weak_found(fe, -12.0, &spurious), 9);
  EXPECT_EQ(spurious, 0);
  FrontEnd before(soundmap32());
  spurious = 0;
  EXPECT_LE(weak_found(before, -12.0, &spurious), 2);  // measured 1 of 10
  // The background test decides: made impossible to pass, nothing is detected.
  FrontEndParams strict;
  strict.mlf.min_peak_to_floor = 1e6;
  FrontEnd none(soundmap32(), strict);
  std::mt19937 rng(3);
  EXPECT_TRUE(none.process_spectra(overlapping(none.dsbf(), 10.0, 70.0, -12.0, rng))
                  .detections.empty());
}
