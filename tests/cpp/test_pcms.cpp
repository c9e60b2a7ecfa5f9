// PCMs core: binarizer invariance, seeded k-means, model-set decision (paper III-B).
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "soundmap/pcms.hpp"

using namespace soundmap;

namespace {
// Magnitude spectrum of a harmonic tone (f0) plus a little noise, 513 bins.
Eigen::VectorXf tone(double f0, std::mt19937& rng, float gain = 1.0f) {
  std::normal_distribution<float> n(0.0f, 0.01f);
  Eigen::VectorXf m(513);
  for (int k = 0; k < 513; ++k) {
    const double f = k * 16000.0 / 1024;
    double v = 0;
    for (int h = 1; h * f0 < 8000; ++h) v += std::exp(-0.5 * std::pow((f - h * f0) / 10.0, 2)) / h;
    m[k] = gain * static_cast<float>(v + std::abs(n(rng)));
  }
  return m;
}
}  // namespace

TEST(Pcms, BinarizerIsLevelInvariantAndSized) {
  SpectrumBinarizer b;
  std::mt19937 rng(1);
  const Eigen::VectorXf m = tone(200, rng);
  const Eigen::VectorXf m2 = 50.0f * m;
  std::vector<int> a, c;
  b.set_bits(m.data(), a);
  b.set_bits(m2.data(), c);
  EXPECT_EQ(a, c);
  EXPECT_EQ(b.bands(), 32);  // the default of python/soundmap/config.py PcmsConfig
  EXPECT_EQ(b.dims(), 32 * 7 + 31);  // 7 level planes + the slope plane
  BinarizerParams p;
  p.pitch_levels = {0.5};
  EXPECT_GT(SpectrumBinarizer(p).dims(), b.dims());
  p.bands = 200;  // triangles narrower than the FFT grid
  EXPECT_THROW(SpectrumBinarizer{p}, std::invalid_argument);
  const Eigen::VectorXf zero = Eigen::VectorXf::Zero(513);
  EXPECT_EQ(b.set_bits(zero.data(), a), 0);
}

TEST(Pcms, KMeansIsSeeded) {
  std::mt19937 rng(3);
  std::bernoulli_distribution coin(0.5);
  BinaryFrames x(60, 32);
  for (int i = 0; i < 60; ++i)
    for (int j = 0; j < 32; ++j) x(i, j) = coin(rng) ? 1.0f : 0.0f;
  const auto r1 = kmeans(x, 5, 42), r2 = kmeans(x, 5, 42);
  EXPECT_TRUE(r1.centroids.isApprox(r2.centroids));
  EXPECT_THROW(kmeans(x, 61, 1), std::invalid_argument);
}

TEST(Pcms, ModelSetIdentifiesAndRejects) {
  SpectrumBinarizer b;
  std::mt19937 rng(5);
  std::vector<PitchClusterMap> models;
  for (double f0 : {150.0, 400.0}) {
    Eigen::MatrixXf mags(40, 513);
    for (int i = 0; i < 40; ++i) mags.row(i) = tone(f0 * (1 + 0.01 * (i % 5)), rng).transpose();
    models.push_back(
        PitchClusterMap::train(f0 < 200 ? "low" : "high", b.binarize(mags), 15, 0, 3.0));
  }
  PcmsModelSet set(BinarizerParams{}, models);
  const Eigen::VectorXf low = tone(152, rng, 3.0f), high = tone(402, rng, 0.2f);
  EXPECT_EQ(set.identify(low.data()).nearest, 0);
  EXPECT_EQ(set.identify(high.data()).nearest, 1);
  EXPECT_GT(set.identify(low.data()).margin, 0.1f);
  Eigen::VectorXf noise(513);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int k = 0; k < 513; ++k) noise[k] = u(rng);
  EXPECT_EQ(set.identify(noise.data()).model, -1);  // far from both: unknown
  DecisionParams loose;
  loose.unknown_scale = 1e3;
  set.set_decision(loose);
  EXPECT_EQ(set.identify(low.data()).model, 0);
  EXPECT_EQ(set.identify(high.data()).model, 1);
}
