#include <gtest/gtest.h>

#include <cmath>

#include "soundmap/array.hpp"
#include "soundmap/array_io.hpp"
#include "soundmap/stft.hpp"

using soundmap::Stft;

TEST(Stft, SinusoidPeaksAtItsBin) {
  const Stft stft(2);
  const int n = stft.params().frame_length;
  Eigen::MatrixXf frame(2, n);
  const double f0 = stft.bin_frequency(100);  // exactly on bin 100 (1562.5 Hz)
  for (int i = 0; i < n; ++i) {
    frame(0, i) = static_cast<float>(std::sin(2 * M_PI * f0 * i / 16000.0));
    frame(1, i) = 0.5f * frame(0, i);
  }
  const soundmap::Spectra s = stft.forward(frame);
  ASSERT_EQ(s.rows(), 2);
  ASSERT_EQ(s.cols(), n / 2 + 1);
  Eigen::Index arg = 0;
  s.row(0).cwiseAbs().maxCoeff(&arg);
  EXPECT_EQ(arg, 100);
  // Hann-windowed sinusoid on a bin: |X| = n/4 · amplitude.
  EXPECT_NEAR(std::abs(s(0, 100)), n / 4.0, 1e-2 * n);
  EXPECT_NEAR(std::abs(s(1, 100)) / std::abs(s(0, 100)), 0.5, 1e-5);
}

TEST(Stft, OverlapAddReconstructsTheSignal) {
  const Stft stft(1);
  const int n = stft.params().frame_length, hop = stft.params().hop_length;
  const int len = n * 6;
  Eigen::VectorXf x(len);
  for (int i = 0; i < len; ++i) x(i) = static_cast<float>(std::sin(0.01 * i) + 0.3 * std::cos(0.37 * i));
  Eigen::VectorXf y = Eigen::VectorXf::Zero(len);
  for (int start = 0; start + n <= len; start += hop) {
    const Eigen::MatrixXf frame = x.segment(start, n).transpose();
    const soundmap::Spectra s = stft.forward(frame);
    y.segment(start, n) += stft.inverse(s.row(0).transpose());
  }
  // Away from the first and last half frame the periodic Hann windows sum to one.
  const Eigen::VectorXf err = (y - x).segment(n, len - 2 * n);
  EXPECT_LT(err.cwiseAbs().maxCoeff(), 1e-4f);
}

TEST(Stft, RefusesWrongShapes) {
  const Stft stft(4);
  EXPECT_THROW(stft.forward(Eigen::MatrixXf::Zero(3, 1024)), std::invalid_argument);
  EXPECT_THROW(stft.forward(Eigen::MatrixXf::Zero(4, 1000)), std::invalid_argument);
  EXPECT_THROW(Stft(0), std::invalid_argument);
}

TEST(ArrayGeometry, RejectsDuplicateMics) {
  Eigen::Matrix3Xd m(3, 3);
  m << 0, 0.1, 0.1, 0, 0, 0, 0, 0, 0;
  EXPECT_THROW(soundmap::ArrayGeometry("dup", m), std::invalid_argument);
}

TEST(ArrayGeometry, LoadsShippedArrays) {
  const auto g = soundmap::load_array_json(std::string(SOUNDMAP_DATA_DIR) + "/arrays/circular8.json");
  EXPECT_EQ(g.size(), 8);
  EXPECT_NEAR(g.horizontal_radius(), 0.1, 1e-5);  // file keeps 6 decimals
}
