// The source map: one entry per physical sound over the whole run (source_map.hpp).
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "soundmap/constants.hpp"
#include "soundmap/source_map.hpp"
#include "soundmap/triangulation.hpp"

using namespace soundmap;

namespace {

MapBearing ray(double t, const Eigen::Vector2d& from, const Eigen::Vector2d& src, double noise) {
  MapBearing b;
  b.t = t;
  b.from = from;
  b.bearing = std::atan2(src.y() - from.y(), src.x() - from.x()) + noise;
  return b;
}

// Feeds one stream's observations of `src` while the robot drives from a to b over [t0, t1].
void drive(SourceMap& map, int stream, const Eigen::Vector2d& src, const Eigen::Vector2d& a,
           const Eigen::Vector2d& b, double t0, double t1, std::mt19937& g,
           const std::string& label = "duck", double noise_deg = 1.0) {
  std::normal_distribution<double> nd(0.0, noise_deg * kDeg);
  for (double t = t0; t <= t1 + 1e-9; t += 0.032) {
    const double f = (t - t0) / std::max(t1 - t0, 1e-9);
    SourceMapInput in;
    in.stream = stream;
    in.bearing = ray(t, a + f * (b - a), src, nd(g));
    in.label = label;
    map.update(t, {in}, {});
  }
  map.update(t1 + 0.032, {}, {stream});  // the stream ends
}

}  // namespace

TEST(SourceMap, FitPositionIsExactOnNoiselessRays) {
  std::vector<MapBearing> b;
  const Eigen::Vector2d src(2.0, 3.0);
  for (int k = 0; k < 40; ++k) b.push_back(ray(0.0, Eigen::Vector2d(-2.0 + 0.1 * k, 0.0), src, 0));
  Eigen::Vector2d p = Eigen::Vector2d::Constant(std::nan(""));
  Eigen::Matrix2d cov;
  ASSERT_TRUE(fit_position(b, 1.0 * kDeg, 1.5, 15.0, p, cov));
  EXPECT_LT((p - src).norm(), 1e-6);
  // Parallel rays fix no position.
  std::vector<MapBearing> par;
  for (int k = 0; k < 10; ++k) {
    MapBearing q;
    q.from = Eigen::Vector2d(0.1 * k, 0.0);
    q.bearing = 0.0;
    par.push_back(q);
  }
  Eigen::Vector2d p2 = Eigen::Vector2d::Constant(std::nan(""));
  EXPECT_FALSE(fit_position(par, 1.0 * kDeg, 1.5, 15.0, p2, cov));
}

TEST(SourceMap, StreamsOfOneSoundAreOneSourceAcrossAPause) {
  SourceMap map({}, {"duck", "dog"});
  std::mt19937 g(1);
  const Eigen::Vector2d src(1.0, 3.0);
  drive(map, 0, src, {-3.0, 0.0}, {-1.0, 0.0}, 0.0, 5.0, g);
  drive(map, 7, src, {0.0, 0.0}, {2.0, 0.0}, 9.0, 14.0, g);  // after a 4-s pause, a new stream
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_TRUE(s[0].positioned);
  EXPECT_LT((s[0].position - src).norm(), 0.15);
  EXPECT_EQ(s[0].streams, (std::vector<int>{0, 7}));
  EXPECT_EQ(s[0].spans.size(), 2u);
  EXPECT_EQ(s[0].label, "duck");
}

TEST(SourceMap, TwoSoundsStayTwoAndADistantOneIsNew) {
  SourceMap map({}, {"duck", "dog"});
  std::mt19937 g(2);
  drive(map, 0, {1.0, 3.0}, {-3.0, 0.0}, {1.0, 0.0}, 0.0, 10.0, g, "duck");
  drive(map, 1, {1.0, -3.0}, {1.0, 0.0}, {-3.0, 0.0}, 11.0, 21.0, g, "dog");
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 2u);
  EXPECT_EQ(s[0].label, "duck");
  EXPECT_EQ(s[1].label, "dog");
  EXPECT_LT((s[0].position - Eigen::Vector2d(1.0, 3.0)).norm(), 0.15);
  EXPECT_LT((s[1].position - Eigen::Vector2d(1.0, -3.0)).norm(), 0.15);
}

TEST(SourceMap, TwoDirectionOnlyPassesBecomeAPosition) {
  // Each pass drives straight at the sound: its bearings are parallel (direction only). The two
  // passes are 2 m apart; together they fix the position.
  SourceMap map({}, {"duck", "dog"});
  std::mt19937 g(3);
  const Eigen::Vector2d src(0.0, 4.0);
  drive(map, 0, src, {-2.0, 0.0}, {-1.7, 0.6}, 0.0, 2.0, g);
  auto s = map.sources();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_FALSE(s[0].positioned);
  drive(map, 5, src, {2.0, 0.0}, {1.7, 0.6}, 20.0, 22.0, g);
  s = map.sources();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_TRUE(s[0].positioned);
  EXPECT_LT((s[0].position - src).norm(), 0.3);
}

TEST(SourceMap, DirectionOnlyPassesOfDifferentLabelsStayApart) {
  // Rays from two vantage points always cross somewhere (Fig. 2's point P): without the same
  // label, two direction-only sightings are not one sound.
  SourceMap map({}, {"duck", "dog"});
  std::mt19937 g(6);
  drive(map, 0, {0.0, 4.0}, {-2.0, 0.0}, {-1.7, 0.6}, 0.0, 2.0, g, "duck");
  drive(map, 5, {0.0, 4.0}, {2.0, 0.0}, {1.7, 0.6}, 20.0, 22.0, g, "dog");
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 2u);
  EXPECT_FALSE(s[0].positioned);
  EXPECT_FALSE(s[1].positioned);
}

TEST(SourceMap, ThreeUnlabelledSightingsFromThreePlacesAreOnePosition) {
  // An intermittent sound PCMs leaves unknown, heard in three short passes, each driving
  // straight at it (direction only). Two rays always cross; the third through the same point
  // (concurrent_rays) makes them one sound, positioned. Without the rule they stay apart.
  const Eigen::Vector2d src(0.0, 4.0);
  for (const bool concurrent : {true, false}) {
    SourceMapParams p;
    p.concurrent_rays = concurrent;
    SourceMap map(p, {"duck", "dog"});
    std::mt19937 g(3);
    drive(map, 0, src, {-2.0, 0.0}, {-1.7, 0.6}, 0.0, 2.0, g, "unknown");
    drive(map, 5, src, {2.0, 0.0}, {1.7, 0.6}, 10.0, 12.0, g, "unknown");
    ASSERT_EQ(map.sources().size(), 2u);  // a crossing alone is no evidence
    drive(map, 9, src, {4.0, 4.0}, {3.4, 4.0}, 20.0, 22.0, g, "unknown");
    const auto s = map.sources();
    if (concurrent) {
      ASSERT_EQ(s.size(), 1u);
      EXPECT_TRUE(s[0].positioned);
      EXPECT_LT((s[0].position - src).norm(), 0.3);
      EXPECT_EQ(s[0].streams, (std::vector<int>{0, 5, 9}));
    } else {
      EXPECT_EQ(s.size(), 3u);
      for (const MapSourceEntry& e : s) EXPECT_FALSE(e.positioned);
    }
  }
}

TEST(SourceMap, DrivingStraightAtASoundMakesNoGhostAtTheRobot) {
  // Near-parallel bearings of a straight approach: with these noise draws the fit converged
  // to a point ~2 cm beside the last vantage point, with a tiny covariance, and was reported
  // as a position (a ghost at the robot). It stays direction-only.
  const Eigen::Vector2d src(0.0, 4.0), end(-1.7, 0.6);
  for (const unsigned seed : {5u, 11u, 13u}) {
    SourceMap map({}, {"duck", "dog"});
    std::mt19937 g(seed);
    drive(map, 0, src, {-2.0, 0.0}, end, 0.0, 2.0, g, "unknown");
    const auto s = map.sources();
    ASSERT_EQ(s.size(), 1u);
    EXPECT_TRUE(!s[0].positioned || (s[0].position - end).norm() > 0.5) << "seed " << seed;
  }
}

TEST(SourceMap, ThreeUnlabelledSoundsWhoseRaysAreNotConcurrentStayApart) {
  // Three sounds, each heard from its own place: every pair of rays crosses, but no third ray
  // passes through a crossing, so nothing is merged.
  SourceMap map({}, {"duck", "dog"});
  std::mt19937 g(12);
  drive(map, 0, {0.0, 4.0}, {-2.0, 0.0}, {-1.7, 0.6}, 0.0, 2.0, g, "unknown");
  drive(map, 5, {2.5, 6.0}, {2.0, 0.0}, {2.05, 0.6}, 10.0, 12.0, g, "unknown");
  drive(map, 9, {-3.0, 5.0}, {4.0, 4.0}, {3.4, 4.0}, 20.0, 22.0, g, "unknown");
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 3u);
  for (const MapSourceEntry& e : s) EXPECT_FALSE(e.positioned);
}

TEST(SourceMap, TwoSoundsHeardFromOnePlaceDoNotMakeAGhostPosition) {
  // The robot drives straight at one sound (direction only), then, standing where it arrived,
  // hears another sound far to its side. The two rays cross at the robot (a ghost): with no
  // label to say they are one sound (the second is unlabelled), they stay two sources.
  SourceMap map({}, {"duck", "dog"});
  std::mt19937 g(8);
  const Eigen::Vector2d far(7.0, -1.35), side(2.0, -2.45);
  drive(map, 0, far, {-1.8, -1.2}, {2.8, -0.95}, 0.0, 11.0, g, "duck");
  drive(map, 1, side, {2.8, -0.95}, {2.8, -0.95}, 11.1, 12.0, g, "unknown");
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 2u);
  for (const MapSourceEntry& e : s) {
    // Neither is placed at the crossing (near the robot, 2-4 m from both sounds).
    if (e.positioned) {
      EXPECT_LT(std::min((e.position - far).norm(), (e.position - side).norm()), 0.5);
    }
  }
}

TEST(SourceMap, MemoryPerSourceIsBounded) {
  SourceMapParams p;
  p.max_chunks = 8;
  SourceMap map(p, {"duck"});
  std::mt19937 g(4);
  drive(map, 0, {1.0, 3.0}, {-3.0, 0.0}, {3.0, 0.0}, 0.0, 60.0, g);
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_GT(s[0].observations, 1800);  // every bearing counted ...
  EXPECT_LT((s[0].position - Eigen::Vector2d(1.0, 3.0)).norm(), 0.15);  // ... few kept
}

TEST(SourceMap, LabelPosteriorUsesEveryFramesDistancesAndAnOpenSet) {
  SourceMapParams p;
  p.temperature = 10.0;
  p.unknown_margin = 3.0;
  p.excess_cap = 6.0;
  SourceMap map(p, {"duck", "dog", "cat"});
  std::mt19937 g(5);
  std::normal_distribution<double> nd(0.0, 1.0 * kDeg);
  const Eigen::Vector2d known(1.0, 3.0), odd(1.0, -3.0);
  for (int k = 0; k < 300; ++k) {
    const double t = 0.032 * k;
    const Eigen::Vector2d from(-3.0 + 0.4 * t, 0.0);
    SourceMapInput a, b;
    a.stream = 0;
    a.bearing = ray(t, from, known, nd(g));
    a.label = "unknown";  // no frame passes the per-frame threshold ...
    a.distances = {50.0f, 52.0f, 58.0f};  // ... but duck is consistently 2 nats nearer
    b.stream = 1;
    b.bearing = ray(t, from, odd, nd(g));
    b.label = "unknown";
    // The nearest model changes every frame: on average each is 4 nats (capped) from nearest.
    b.distances = {58.0f, 58.0f, 58.0f};
    b.distances[static_cast<size_t>(k % 3)] = 50.0f;
    map.update(t, {a, b}, {});
  }
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 2u);
  EXPECT_EQ(s[0].label, "duck");
  EXPECT_EQ(s[1].label, "unknown");  // nearest scatters between the models: unlike both
  double total = 0.0;
  for (const auto& [label, prob] : s[0].probabilities) total += prob;
  EXPECT_NEAR(total, 1.0, 1e-9);
  EXPECT_EQ(s[0].probabilities.back().first, "unknown");
}

TEST(SourceMap, RefusesBadParameters) {
  SourceMapParams p;
  p.bearing_sigma_deg = 0.0;
  EXPECT_THROW(SourceMap{p}, std::invalid_argument);
  p = {};
  p.temperature = -1.0;
  EXPECT_THROW(SourceMap{p}, std::invalid_argument);
  p = {};
  p.min_probability = 2.0;
  EXPECT_THROW(SourceMap{p}, std::invalid_argument);
  p = {};
  p.concurrent_gate = 0.0;
  EXPECT_THROW(SourceMap{p}, std::invalid_argument);
}

namespace {

// The paper's room's top wall: y = 5 from x = -9 to 9, facing down into the room.
std::vector<Wall> top_wall() {
  Wall w;
  w.a = {-9.0, 5.0};
  w.b = {9.0, 5.0};
  w.normal = {0.0, -1.0};
  return {w};
}

// From one place over [t0, t1], every frame one bearing of each (stream, source).
void hear(SourceMap& map, const std::vector<std::pair<int, Eigen::Vector2d>>& sounds,
          const Eigen::Vector2d& from, double t0, double t1, std::mt19937& g) {
  std::normal_distribution<double> nd(0.0, 1.0 * kDeg);
  for (double t = t0; t <= t1 + 1e-9; t += 0.032) {
    std::vector<SourceMapInput> in;
    for (const auto& [stream, src] : sounds) {
      SourceMapInput q;
      q.stream = stream;
      q.bearing = ray(t, from, src, nd(g));
      q.label = "duck";
      in.push_back(q);
    }
    map.update(t, in, {});
  }
  std::vector<int> ended;
  for (const auto& [stream, src] : sounds) ended.push_back(stream);
  map.update(t1 + 0.032, {}, ended);
}

// A real sound at (3, 2) heard along a 6-m drive (a positioned source), then from one vantage
// point for 3 s, together with its first-order image in the top wall, (3, 8) (a direction
// only) -- or, with `image_alone`, the image direction heard while the sound is silent.
void real_and_image(SourceMap& map, std::mt19937& g, bool image_alone = false) {
  drive(map, 0, {3.0, 2.0}, {-3.0, -1.0}, {3.0, -1.0}, 0.0, 20.0, g);
  if (image_alone) {
    hear(map, {{1, {3.0, 8.0}}}, {-3.0, 0.0}, 25.0, 28.0, g);
  } else {
    hear(map, {{2, {3.0, 2.0}}, {1, {3.0, 8.0}}}, {-3.0, 0.0}, 21.0, 24.0, g);
  }
}

}  // namespace

TEST(SourceMap, AWallImageOfAPositionedSourceIsAReflection) {
  // Without walls the image is a (false) direction-only source of its own.
  {
    SourceMap map({}, {"duck", "dog"});
    std::mt19937 g(11);
    real_and_image(map, g);
    const auto s = map.sources();
    ASSERT_EQ(s.size(), 2u);
    EXPECT_TRUE(s[0].positioned);
    EXPECT_FALSE(s[1].positioned);
    EXPECT_TRUE(map.reflections().empty());
  }
  SourceMap map({}, {"duck", "dog"});
  map.set_walls(top_wall());
  std::mt19937 g(11);
  real_and_image(map, g);
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 1u);  // only the sound
  EXPECT_TRUE(s[0].positioned);
  EXPECT_LT((s[0].position - Eigen::Vector2d(3.0, 2.0)).norm(), 0.15);
  EXPECT_EQ(s[0].streams, (std::vector<int>{0, 2}));  // the image not merged into it
  const auto r = map.reflections();
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0].of, s[0].id);
  EXPECT_EQ(r[0].wall, 0);
  EXPECT_EQ(r[0].streams, std::vector<int>{1});
  EXPECT_LT((r[0].image - Eigen::Vector2d(3.0, 8.0)).norm(), 0.2);
  EXPECT_LE(r[0].residual, map.params().gate);
  // Its stream's estimates point at no source.
  EXPECT_EQ(map.source_of_stream(1), -1);
  EXPECT_EQ(map.source_of_stream(0), s[0].id);
}

TEST(SourceMap, AnImageHeardFromOnePlaceNeedsParallaxWhenAsked) {
  // reflection_needs_parallax (the explorer's setting): heard from one vantage point, the image's
  // bearings fit a sound standing in the room on the same ray too, so it stays a direction-only
  // source; heard again from 4 m away, the geometry decides: a reflection.
  SourceMapParams p;
  p.reflection_needs_parallax = true;
  SourceMap map(p, {"duck", "dog"});
  map.set_walls(top_wall());
  std::mt19937 g(11);
  real_and_image(map, g);
  auto s = map.sources();
  ASSERT_EQ(s.size(), 2u);
  EXPECT_TRUE(s[0].positioned);
  EXPECT_FALSE(s[1].positioned);
  EXPECT_TRUE(map.reflections().empty());
  hear(map, {{2, {3.0, 2.0}}, {1, {3.0, 8.0}}}, {1.0, 0.0}, 25.0, 28.0, g);
  s = map.sources();
  ASSERT_EQ(s.size(), 1u);
  EXPECT_TRUE(s[0].positioned);
  ASSERT_EQ(map.reflections().size(), 1u);
  EXPECT_LT((map.reflections()[0].image - Eigen::Vector2d(3.0, 8.0)).norm(), 0.2);
}

TEST(SourceMap, TheImageDirectionHeardWhileTheSoundIsSilentIsKept) {
  // A reflection exists only while its source sounds.
  SourceMap map({}, {"duck", "dog"});
  map.set_walls(top_wall());
  std::mt19937 g(11);
  real_and_image(map, g, true);
  EXPECT_EQ(map.sources().size(), 2u);
  EXPECT_TRUE(map.reflections().empty());
}

TEST(SourceMap, ARealSoundInTheImagesDirectionIsKept) {
  // A second sound at (0, 4): on the ray from (-3, 0) towards the image (3, 8), but inside the
  // room, and heard along a drive that positions it.
  SourceMap map({}, {"duck", "dog"});
  map.set_walls(top_wall());
  std::mt19937 g(12);
  drive(map, 0, {3.0, 2.0}, {-3.0, -1.0}, {3.0, -1.0}, 0.0, 20.0, g, "duck");
  drive(map, 1, {0.0, 4.0}, {-3.0, 0.0}, {1.0, 0.0}, 21.0, 29.0, g, "dog");
  const auto s = map.sources();
  ASSERT_EQ(s.size(), 2u);
  EXPECT_TRUE(s[1].positioned);
  EXPECT_LT((s[1].position - Eigen::Vector2d(0.0, 4.0)).norm(), 0.2);
  EXPECT_TRUE(map.reflections().empty());
  EXPECT_EQ(map.source_of_stream(1), s[1].id);
}

TEST(SourceMap, WallsAreChecked) {
  SourceMap map;
  Wall w;
  w.a = w.b = {1.0, 1.0};
  EXPECT_THROW(map.set_walls({w}), std::invalid_argument);
  EXPECT_NO_THROW(map.set_walls(top_wall()));
  EXPECT_EQ(map.walls().size(), 1u);
}
