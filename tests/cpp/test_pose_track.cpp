// Given poses interpolated to frame times (pose_track.hpp).
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "soundmap/pose_track.hpp"

using namespace soundmap;

TEST(PoseTrack, InterpolatesPositionAndTheShortWayAroundTheHeading) {
  // The heading crosses +-pi between the two poses: 3.0 rad -> -3.0 rad is a 0.283-rad left
  // turn, not a 6-rad right turn, so the midpoint lies at pi (wrapped), not at 0.
  const PoseTrack p({0.0, 1.0}, {0.0, 2.0}, {1.0, 1.0}, {3.0, -3.0});
  const Pose2D m = p.at(0.5);
  EXPECT_DOUBLE_EQ(m.x, 1.0);
  EXPECT_DOUBLE_EQ(m.y, 1.0);
  EXPECT_NEAR(std::abs(m.theta), M_PI, 1e-12);
  EXPECT_DOUBLE_EQ(p.at(1.0).theta, -3.0);
  EXPECT_EQ(p.health_at(0.5), "tracking");
  EXPECT_FALSE(p.has_health());
}

TEST(PoseTrack, RefusesTimesOutsideTheTrackAndUnsortedOrBadPoses) {
  PoseTrack p({0.0, 1.0}, {0.0, 0.0}, {0.0, 0.0}, {0.0, 0.0});
  EXPECT_NO_THROW(p.at(1.0 + 5e-10));
  EXPECT_THROW(p.at(1.01), std::out_of_range);
  EXPECT_THROW(p.at(-0.01), std::out_of_range);
  EXPECT_THROW(p.add(1.0, 0.0, 0.0, 0.0), std::invalid_argument);  // not after t = 1
  EXPECT_THROW(p.add(2.0, NAN, 0.0, 0.0), std::invalid_argument);
  EXPECT_THROW(p.add(2.0, 0.0, 0.0, 0.0, "tracking"), std::invalid_argument);  // all or none
  EXPECT_THROW(PoseTrack({0.0}, {0.0}, {0.0}, {0.0}, {"fine"}), std::invalid_argument);
}

TEST(PoseTrack, AFrameBetweenTwoPosesTakesTheWorseHealth) {
  const PoseTrack p({0.0, 1.0, 2.0, 3.0}, {0, 0, 0, 0}, {0, 0, 0, 0}, {0, 0, 0, 0},
                    {"tracking", "uncertain", "lost", "tracking"});
  EXPECT_TRUE(p.has_health());
  EXPECT_EQ(p.health_at(0.0), "uncertain");  // between tracking (t 0) and uncertain (t 1)
  EXPECT_EQ(p.health_at(1.5), "lost");
  EXPECT_EQ(p.health_at(2.5), "lost");
  EXPECT_EQ(p.health_at(3.0), "tracking");  // the last pose itself
}
