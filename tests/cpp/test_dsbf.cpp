#include <gtest/gtest.h>

#include <ctime>
#include <cmath>
#include <random>

#include "soundmap/array_io.hpp"
#include "soundmap/dsbf.hpp"

using namespace soundmap;

namespace {
ArrayGeometry soundmap32() { return load_array_json(SOUNDMAP_DATA_DIR "/arrays/soundmap32.json"); }

// Two far-field sources with random spectra plus a little white noise.
Spectra scene(const Dsbf& d, std::mt19937& rng) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  Spectra x = Spectra::Zero(d.mics(), d.bins());
  for (double az : {37.0, 201.5}) {
    const Spectra a = d.point_source(az);
    for (int k = 0; k < d.bins(); ++k) x.col(k) += a.col(k) * std::complex<float>(n(rng), n(rng));
  }
  for (int k = 0; k < d.bins(); ++k)
    for (int m = 0; m < d.mics(); ++m) x(m, k) += 0.1f * std::complex<float>(n(rng), n(rng));
  return x;
}
}  // namespace

TEST(Dsbf, CoarseScanMatchesDirectComputation) {
  const Dsbf d(soundmap32());
  EXPECT_TRUE(d.symmetric());
  std::mt19937 rng(3);
  const Spectra x = scene(d, rng);
  const SpatialSpectrum s = d.spectrum(x);
  const Eigen::MatrixXd ref = d.direct_band_power(x);
  for (int b = 0; b < d.bands(); ++b) {
    EXPECT_LT(d.scan_directions(b), d.directions());
    const double err = (s.band_power.row(b).cast<double>() - ref.row(b)).cwiseAbs().maxCoeff();
    std::printf("band %d: scan %d, max rel error %.2e\n", b, d.scan_directions(b), err / ref.row(b).maxCoeff());
    EXPECT_LT(err / ref.row(b).maxCoeff(), 1e-4) << "band " << b;
  }
}

TEST(Dsbf, GenericPathAgreesAndPeaksAtSource) {
  // circular8 is centro-symmetric too; break the symmetry by moving one mic.
  ArrayGeometry g = soundmap32();
  Eigen::Matrix3Xd mics = g.mics();
  mics(0, 0) += 0.013;
  const Dsbf d(ArrayGeometry("odd", mics));
  EXPECT_FALSE(d.symmetric());
  std::mt19937 rng(4);
  const Spectra x = scene(d, rng);
  const SpatialSpectrum s = d.spectrum(x);
  const Eigen::MatrixXd ref = d.direct_band_power(x);
  const double err = (s.band_power.cast<double>() - ref).cwiseAbs().maxCoeff();
  EXPECT_LT(err / ref.maxCoeff(), 1e-4);
  // A lone whitened source peaks at 1 at its direction.
  const SpatialSpectrum one = d.spectrum(d.point_source(120.0));
  Eigen::Index arg;
  EXPECT_NEAR(one.power.maxCoeff(&arg), 1.0, 1e-3);
  EXPECT_EQ(arg, 120);
}

TEST(Dsbf, NearFieldFocusAndEnhancement) {
  DsbfParams p;
  p.focus_distance = 1.5;
  const Dsbf d(soundmap32(), p);
  EXPECT_FALSE(d.symmetric());
  const Spectra x = d.point_source(300.0);
  Eigen::Index arg;
  d.spectrum(x).power.maxCoeff(&arg);
  EXPECT_EQ(arg, 300);
  const Eigen::MatrixXcf e = d.enhance(x, {300.0, 100.0});
  EXPECT_NEAR(std::abs(e(0, 150)), 1.0, 1e-3);  // steered at the source: unit gain
  EXPECT_LT(std::abs(e(1, 150)), 0.5);
}

TEST(Dsbf, RejectsWrongShape) {
  const Dsbf d(soundmap32());
  EXPECT_THROW(d.spectrum(Spectra::Zero(8, 513)), std::invalid_argument);
  DsbfParams p;
  p.azimuth_step_deg = 0.7;
  EXPECT_THROW(Dsbf(soundmap32(), p), std::invalid_argument);
}

TEST(Dsbf, TimingReport) {
  const Dsbf d(soundmap32());
  std::mt19937 rng(5);
  const Spectra x = scene(d, rng);
  SpatialSpectrum s;
  d.spectrum(x, s);
  const int n = 2000;
  const std::clock_t t0 = std::clock();  // CPU time: the machine is shared
  for (int i = 0; i < n; ++i) d.spectrum(x, s);
  const double us = 1e6 * static_cast<double>(std::clock() - t0) / CLOCKS_PER_SEC / n;
  std::printf("DSBF spatial spectrum: %.1f us per frame (%d bands, scans:", us, d.bands());
  for (int b = 0; b < d.bands(); ++b) std::printf(" %d", d.scan_directions(b));
  std::printf(")\n");
  EXPECT_GT(s.power.maxCoeff(), 0.0f);
}
