// Sound streams (eq. 2-3), RANSAC triangulation (Table I) and the sound map.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "soundmap/sound_map.hpp"
#include "soundmap/tracking.hpp"
#include "soundmap/triangulation.hpp"

using namespace soundmap;

namespace {

// A straight 2-s window at 0.4 m/s along +x, source at `src`.
void window(const Eigen::Vector2d& src, double noise_rad, unsigned seed, Eigen::VectorXd& x,
            Eigen::VectorXd& y, Eigen::VectorXd& phi) {
  const int n = 63;
  x.resize(n);
  y.resize(n);
  phi.resize(n);
  std::mt19937 g(seed);
  std::normal_distribution<double> nd(0.0, 1.0);
  for (int k = 0; k < n; ++k) {
    x[k] = 0.4 * (k - 31) * 0.032;
    y[k] = 0.0;
    phi[k] = std::atan2(src.y() - y[k], src.x() - x[k]) + noise_rad * nd(g);
  }
}

}  // namespace

TEST(Triangulation, WrapAngle) {
  EXPECT_NEAR(wrap_angle(3 * M_PI), M_PI, 1e-12);
  EXPECT_NEAR(wrap_angle(-M_PI / 2 - 2 * M_PI), -M_PI / 2, 1e-12);
  EXPECT_NEAR(wrap_angle(0.1), 0.1, 1e-15);
}

TEST(Triangulation, NoiselessIsExactAndCovarianceIsSmall) {
  const RansacTriangulator tri;
  Eigen::VectorXd x, y, phi;
  const Eigen::Vector2d src(0.5, 2.0);
  window(src, 0.0, 1, x, y, phi);
  const SourceEstimate e = tri.estimate(x, y, phi, 3);
  ASSERT_EQ(e.kind, EstimateKind::Position) << e.reason;
  EXPECT_LT((e.position - src).norm(), 1e-6);
  EXPECT_LT((e.cross_point_mean - src).norm(), 1e-9);
  EXPECT_LE(e.cross_points, 24 * 23 / 2);
  EXPECT_GT(e.inlier_cross_points, e.cross_points / 2);
  // Noise floor 0.5 deg: the covariance is that of the floor, not zero.
  EXPECT_GT(e.covariance.trace(), 0.0);
  EXPECT_LT(std::sqrt(e.covariance.trace()), 0.05);
}

TEST(Triangulation, DeterministicForOneSalt) {
  const RansacTriangulator tri;
  Eigen::VectorXd x, y, phi;
  window(Eigen::Vector2d(-1.0, 2.0), 3.0 * M_PI / 180, 5, x, y, phi);
  const SourceEstimate a = tri.estimate(x, y, phi, 7), b = tri.estimate(x, y, phi, 7);
  EXPECT_EQ(a.position, b.position);
  EXPECT_EQ(a.covariance, b.covariance);
}

TEST(Triangulation, OutliersAreRejected) {
  const RansacTriangulator tri;
  Eigen::VectorXd x, y, phi;
  const Eigen::Vector2d src(0.0, 2.0);
  window(src, 2.0 * M_PI / 180, 9, x, y, phi);
  const SourceEstimate clean = tri.estimate(x, y, phi, 1);
  for (int k = 0; k < phi.size(); k += 5) phi[k] = wrap_angle(phi[k] + 2.0);  // 20 % gross
  const SourceEstimate dirty = tri.estimate(x, y, phi, 1);
  ASSERT_EQ(dirty.kind, EstimateKind::Position) << dirty.reason;
  EXPECT_LE(dirty.inlier_bearings, 63 - 12);
  EXPECT_LT((dirty.position - clean.position).norm(), 0.1);
}

TEST(Triangulation, ParallelBearingsGiveDirection) {
  const RansacTriangulator tri;
  Eigen::VectorXd x, y, phi;
  window(Eigen::Vector2d(6.0, 0.0), 3.0 * M_PI / 180, 2, x, y, phi);  // straight ahead
  const SourceEstimate e = tri.estimate(x, y, phi);
  EXPECT_EQ(e.kind, EstimateKind::Direction);
  EXPECT_EQ(e.reason, "bearings_parallel");
  EXPECT_NEAR(e.bearing, 0.0, 2.0 * M_PI / 180);
}

TEST(Tracking, TwoSoundsTwoStreamsMajorityLabel) {
  StreamTracker tr;
  std::mt19937 g(4);
  std::normal_distribution<double> nd(0.0, 3.0 * M_PI / 180);
  for (int k = 0; k < 60; ++k) {
    const double t = 0.032 * (k + 1);
    const Pose2D pose{0.4 * t, 0.0, 0.0};
    std::vector<Observation> obs = {
        {std::atan2(2.0, -pose.x) + nd(g), k % 4 ? "cat" : "dog", 1.0, {}},
        {std::atan2(-2.0, 3.0 - pose.x) + nd(g), "dog", 1.0, {}}};
    const std::vector<int> ids = tr.update(t, pose, obs);
    ASSERT_EQ(ids.size(), 2u);
    EXPECT_NE(ids[0], ids[1]);
  }
  ASSERT_EQ(tr.live().size(), 2u);
  EXPECT_EQ(tr.live()[0].label(), "cat");
  EXPECT_EQ(tr.live()[0].votes.at("dog"), 15);
  EXPECT_EQ(tr.live()[1].label(), "dog");
  EXPECT_THROW(tr.update(0.0, Pose2D{}, {}), std::invalid_argument);
}

TEST(Tracking, LabelBreaksTiesBetweenCloseStreams) {
  // Two streams predicted 2 deg either side of an observation: the matching label wins.
  TrackingParams p;
  StreamTracker tr(p);
  const double d = 2.0 * M_PI / 180;
  for (int k = 0; k < 10; ++k) {
    tr.update(0.032 * (k + 1), Pose2D{}, {{-d, "a", 1.0, {}}, {d, "b", 1.0, {}}});
  }
  const std::vector<int> ids = tr.update(0.352, Pose2D{}, {{0.2 * d, "a", 1.0, {}}});
  EXPECT_EQ(ids[0], tr.live()[0].id);
  const std::vector<int> ids2 = tr.update(0.384, Pose2D{}, {{-0.2 * d, "b", 1.0, {}}});
  EXPECT_EQ(ids2[0], tr.live()[1].id);
}

TEST(SoundMap, StreamEndsIntoHistory) {
  SoundMap map;
  double t = 0.0;
  for (int k = 0; k < 80; ++k) {
    t = 0.032 * (k + 1);
    map.update(t, Pose2D{0.4 * t, 0.0, 0.0}, {{std::atan2(2.0, -0.4 * t), "bird", 1.0, {}}});
  }
  ASSERT_EQ(map.sources().size(), 1u);
  EXPECT_EQ(map.sources()[0].estimate.kind, EstimateKind::Position);
  EXPECT_LT((map.sources()[0].estimate.position - Eigen::Vector2d(0.0, 2.0)).norm(), 0.05);
  for (int k = 0; k < 20; ++k) map.update(t += 0.032, Pose2D{0.4 * t, 0.0, 0.0}, {});
  EXPECT_TRUE(map.sources().empty());
  ASSERT_EQ(map.history().size(), 1u);
  EXPECT_EQ(map.history()[0].label, "bird");
  EXPECT_TRUE(map.history()[0].has_fused);
}

TEST(SoundMap, MapLabelNeedsVotesAndAClearWinner) {
  const LabelVoteParams p;  // 2 votes, 1.5 x the runner-up
  EXPECT_EQ(vote_label({{"unknown", 40}, {"bell", 1}}, p), "unknown");   // one stray frame
  EXPECT_EQ(vote_label({{"unknown", 40}, {"bell", 2}}, p), "bell");
  EXPECT_EQ(vote_label({{"bell", 4}, {"phone", 3}}, p), "unknown");      // a close vote
  EXPECT_EQ(vote_label({{"bell", 3}, {"phone", 2}}, p), "bell");
  EXPECT_EQ(vote_label({}, p), "unknown");
  const LabelVoteParams plain{1, 1.0};  // the plain majority of SoundStream::label
  EXPECT_EQ(vote_label({{"unknown", 40}, {"bell", 1}}, plain), "bell");
  EXPECT_THROW(SoundMap({}, {}, {}, LabelVoteParams{0, 1.0}), std::invalid_argument);
  EXPECT_THROW(SoundMap({}, {}, {}, LabelVoteParams{2, 0.5}), std::invalid_argument);

  // A stream that PCMs rejects but for one frame: the stream's own label (tracking) takes the
  // frame's model, the map says unknown.
  SoundMap map;
  for (int k = 0; k < 40; ++k) {
    const double t = 0.032 * (k + 1);
    map.update(t, Pose2D{0.4 * t, 0.0, 0.0},
               {{std::atan2(2.0, -0.4 * t), k == 7 ? "bell" : "unknown", 1.0, {}}});
  }
  ASSERT_EQ(map.sources().size(), 1u);
  EXPECT_EQ(map.tracker().live()[0].label(), "bell");
  EXPECT_EQ(map.sources()[0].label, "unknown");
}
