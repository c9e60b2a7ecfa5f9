#include <gtest/gtest.h>

#include <cmath>

#include "soundmap/background.hpp"

using namespace soundmap;

namespace {
// bands x dirs spectrum: a flat floor `level` per band plus one narrow peak of height 10.
SpatialSpectrum flat(const std::vector<float>& level, int dirs = 360) {
  SpatialSpectrum s;
  s.band_power.resize(static_cast<Eigen::Index>(level.size()), dirs);
  for (size_t b = 0; b < level.size(); ++b) {
    s.band_power.row(static_cast<Eigen::Index>(b)).setConstant(level[b]);
    for (int d = 100; d < 110; ++d) s.band_power(static_cast<Eigen::Index>(b), d) = 10.0f;
  }
  return s;
}
BackgroundParams params(double tau) {
  BackgroundParams p;
  p.background_time_constant = tau;
  p.frame_period = 0.032;
  return p;
}
}  // namespace

TEST(BackgroundSpectrum, FrameLevelIsTheQuantileOverAzimuthPerBand) {
  // A source's lobe covers a minority of directions: the median is the floor, not the peak.
  const Eigen::VectorXf m = BackgroundSpectrum::frame_level(flat({0.1f, 0.3f}), 0.5);
  ASSERT_EQ(m.size(), 2);
  EXPECT_FLOAT_EQ(m[0], 0.1f);
  EXPECT_FLOAT_EQ(m[1], 0.3f);
  // The top quantile is the peak.
  EXPECT_FLOAT_EQ(BackgroundSpectrum::frame_level(flat({0.1f}), 1.0)[0], 10.0f);
}

TEST(BackgroundSpectrum, RisesAtOnceFallsWithItsTimeConstant) {
  BackgroundSpectrum bg(params(0.15));
  EXPECT_EQ(bg.level().size(), 0);
  EXPECT_FLOAT_EQ(bg.update(flat({0.1f}))[0], 0.1f);  // first frame: its own level
  EXPECT_FLOAT_EQ(bg.update(flat({1.0f}))[0], 1.0f);  // louder: taken at once
  // Quieter again: exponential decay toward 0.1 with exp(-0.032 / 0.15) kept per frame.
  const float keep = static_cast<float>(std::exp(-0.032 / 0.15));
  float want = 1.0f;
  for (int i = 0; i < 5; ++i) {
    want = keep * want + (1.0f - keep) * 0.1f;
    EXPECT_NEAR(bg.update(flat({0.1f}))[0], want, 1e-6f);
  }
  EXPECT_GT(bg.level()[0], 0.4f);  // still remembers the loud frames after 5 x 32 ms
  for (int i = 0; i < 60; ++i) bg.update(flat({0.1f}));
  EXPECT_NEAR(bg.level()[0], 0.1f, 1e-3f);  // ~2 s later: back to the floor
  bg.reset();
  EXPECT_EQ(bg.level().size(), 0);
  EXPECT_FLOAT_EQ(bg.update(flat({0.5f}))[0], 0.5f);  // after reset: no history
}

TEST(BackgroundSpectrum, ZeroTimeConstantIsEachFrameAlone) {
  BackgroundSpectrum bg(params(0.0));
  bg.update(flat({1.0f}));
  EXPECT_FLOAT_EQ(bg.update(flat({0.1f}))[0], 0.1f);
  EXPECT_THROW(BackgroundSpectrum(params(-1.0)), std::invalid_argument);
}
