// Acceptance 3 and 5 of issue 5 (paper IV-B, VI-A): collision-free paths within 5% of the shortest
// grid path, continuous curvature, velocity limits, ~0.4 m/s average; clear planning errors.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "soundmap/planning.hpp"

using namespace soundmap;

namespace {
OccupancyMap room() { return OccupancyMap::load_ros(SOUNDMAP_DATA_DIR "/maps/paper_room.yaml"); }

void check_trajectory(const OccupancyMap& map, const Trajectory& tr, const PlanningConfig& cfg, const char* name,
                      double max_ratio = 1.05) {
  const auto inflated = map.inflated(cfg.robot_radius);
  Eigen::MatrixX2d xy(tr.x.size(), 2);
  xy << tr.x, tr.y;
  EXPECT_TRUE(path_is_free(inflated, xy)) << name;
  // Robot-radius clearance checked directly on the raw map too: every occupied cell is >= radius away.
  double min_clear = 1e9;
  for (Eigen::Index k = 0; k < tr.x.size(); k += 2)
    for (int iy = 0; iy < map.height(); ++iy)
      for (int ix = 0; ix < map.width(); ++ix) {
        if (map.at(ix, iy) != OccupancyMap::kOccupied) continue;
        const auto c = map.cell_centre(ix, iy);
        const double dx = std::max(0.0, std::abs(tr.x[k] - c.x()) - 0.05), dy = std::max(0.0, std::abs(tr.y[k] - c.y()) - 0.05);
        min_clear = std::min(min_clear, std::hypot(dx, dy));
      }
  const double dt = tr.t[1] - tr.t[0];
  double max_jump = 0;
  for (Eigen::Index k = 1; k < tr.kappa.size(); ++k) max_jump = std::max(max_jump, std::abs(tr.kappa[k] - tr.kappa[k - 1]));
  const double avg = tr.length / tr.t[tr.t.size() - 1];
  const double ratio = tr.length / tr.grid_path_length;
  std::printf("%s: %.2f m (grid A* %.2f m, ratio %.3f), %.1f s, avg %.3f m/s, max v %.3f, max |omega| %.3f, "
              "max |kappa| %.3f, max kappa jump/sample %.4f 1/m, min clearance %.3f m, %ld subgoals, rate %.0f Hz\n",
              name, tr.length, tr.grid_path_length, ratio, tr.t[tr.t.size() - 1], avg, tr.v.maxCoeff(),
              tr.omega.cwiseAbs().maxCoeff(), tr.kappa.cwiseAbs().maxCoeff(), max_jump, min_clear,
              static_cast<long>(tr.subgoals.rows()), 1.0 / dt);
  EXPECT_GE(min_clear, cfg.robot_radius - 1e-6) << name;
  EXPECT_LE(ratio, max_ratio) << name;
  EXPECT_LE(max_jump, cfg.max_curvature_rate / cfg.rate_hz + 0.01) << name;
  EXPECT_LE(tr.v.maxCoeff(), cfg.max_speed + 1e-9) << name;
  EXPECT_LE(tr.omega.cwiseAbs().maxCoeff(), cfg.max_angular_speed + 1e-6) << name;
  EXPECT_NEAR(avg, cfg.mean_speed, 0.04) << name;
  EXPECT_GE(1.0 / dt, 10.0 - 1e-9);
  EXPECT_NEAR(tr.x[tr.x.size() - 1], xy(xy.rows() - 1, 0), 1e-9);
}
}  // namespace

TEST(Planning, PaperScenarioAcrossTheRoom) {
  const auto map = room();
  PlanningConfig cfg;
  const auto tr = plan_trajectory(map, Eigen::Vector3d(-7.5, -3.5, 0.0), {{7.5, 3.0}, {-6.0, 3.5}}, cfg);
  check_trajectory(map, tr, cfg, "across+back");
  EXPECT_GT(tr.spin_duration, 0.0);  // the reversal at (7.5, 3) is an in-place turn, not a loop
  EXPECT_NEAR(tr.x[tr.x.size() - 1], -6.0, 0.01);
  EXPECT_NEAR(tr.y[tr.y.size() - 1], 3.5, 0.01);
}

TEST(Planning, TourOfTheRoom) {
  const auto map = room();
  PlanningConfig cfg;
  const auto tr = plan_trajectory(map, Eigen::Vector3d(-7.0, -3.5, 0.0), {{-1.5, -2.5}, {5.0, 0.5}, {0.0, 3.0}, {-7.0, 3.0}}, cfg);
  check_trajectory(map, tr, cfg, "tour");
}

// Goals hugging furniture with sharp turns at them (the robot stops and turns in place there).
TEST(Planning, TightTurnsAroundFurniture) {
  const auto map = room();
  PlanningConfig cfg;
  const auto tr = plan_trajectory(map, Eigen::Vector3d(-4.0, -1.0, 1.57), {{-4.0, 3.5}, {3.5, 3.6}, {3.5, 0.5}}, cfg);
  check_trajectory(map, tr, cfg, "tight turns");
}

TEST(Planning, OmplRrtConnectAgreesWithAstar) {
  const auto map = room();
  const auto inflated = map.inflated(0.3);
  double grid_len = 0;
  const auto astar = astar_grid_path(inflated, {-7.5, -3.5}, {7.5, 3.0}, &grid_len);
  const auto simp = ompl_simplify(inflated, astar);
  const auto rrt = ompl_rrt_connect(inflated, {-7.5, -3.5}, {7.5, 3.0}, 1.0);
  auto len = [](const std::vector<Eigen::Vector2d>& p) {
    double l = 0;
    for (std::size_t i = 1; i < p.size(); ++i) l += (p[i] - p[i - 1]).norm();
    return l;
  };
  std::printf("A* grid %.3f m, A*+OMPL simplify %.3f m, RRTConnect+simplifyMax %.3f m\n", grid_len, len(simp), len(rrt));
  EXPECT_LE(len(simp), grid_len + 1e-9);
  EXPECT_LE(len(rrt), 1.10 * grid_len);
  EXPECT_GE(len(rrt), 0.95 * len(simp));
}

TEST(Planning, StartFacingAwayTurnsInPlaceFirst) {
  const auto map = room();
  PlanningConfig cfg;
  const auto tr = plan_trajectory(map, Eigen::Vector3d(0.0, -2.0, 3.0), {{6.0, -2.5}}, cfg);
  check_trajectory(map, tr, cfg, "facing away");
  EXPECT_GT(tr.spin_duration, 1.0);
  EXPECT_NEAR(tr.x[1], 0.0, 1e-9);       // standing still while turning
  EXPECT_GT(std::abs(tr.omega[5]), 0.0);
}

// Below spin_threshold_deg a short hop used to bend its first polynomial hard and crawl at the
// steering-rate limit (the explorer's 0.33-m hop 35 deg off the heading: 40 s at 5 mm/s). The
// planner keeps whichever is faster, turning in place first or not.
TEST(Planning, ShortHopOffTheHeadingTurnsInPlaceInsteadOfCrawling) {
  const auto map = room();
  PlanningConfig cfg;
  const Eigen::Vector3d start(1.349, 2.9006, 2.2134);  // from an exploration of paper-mapping
  const auto hop = plan_trajectory(map, start, {{1.05, 3.0}}, cfg);
  const double T = hop.t[hop.t.size() - 1];
  std::printf("short hop: %.2f m in %.2f s, in-place turn %.2f s\n", hop.length, T, hop.spin_duration);
  EXPECT_LT(T, 5.0);
  EXPECT_GT(hop.spin_duration, 0.5);
  EXPECT_NEAR(hop.x[1], start.x(), 1e-9);  // standing still while turning
  Eigen::MatrixX2d xy(hop.x.size(), 2);
  xy << hop.x, hop.y;
  EXPECT_TRUE(path_is_free(map.inflated(cfg.robot_radius), xy));
  // A 4-m leg from the same pose, 35 deg off: near the mean speed whichever start it takes.
  const double a = start.z() + 35.0 * M_PI / 180.0;
  const Eigen::Vector2d far(start.x() + 4.0 * std::cos(a), start.y() + 4.0 * std::sin(a));
  ASSERT_TRUE(map.is_free_point(far.x(), far.y()));
  const auto leg = plan_trajectory(map, start, {far}, cfg);
  check_trajectory(map, leg, cfg, "4-m leg 35 deg off");
  EXPECT_GT(leg.length / leg.t[leg.t.size() - 1], 0.3);
}

TEST(Planning, ClearErrors) {
  const auto map = room();
  auto msg = [&](const Eigen::Vector3d& s, std::vector<Eigen::Vector2d> g) -> std::string {
    try {
      plan_trajectory(map, s, g);
    } catch (const PlanningError& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(msg({-4.0, 1.5, 0}, {{0, 0}}).find("start"), std::string::npos);                 // in the table
  EXPECT_NE(msg({0, 0, 0}, {{3.5, 2.0}}).find("inside an obstacle"), std::string::npos);      // goal in cabinet
  EXPECT_NE(msg({0, 0, 0}, {{20, 0}}).find("off the map"), std::string::npos);
  EXPECT_NE(msg({0, 0, 0}, {}).find("no goals"), std::string::npos);
  // Two rooms split by a wall: the far room is free but unreachable.
  Eigen::Matrix<std::int8_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> cells(40, 60);
  cells.setConstant(OccupancyMap::kFree);
  cells.col(30).setConstant(OccupancyMap::kOccupied);
  const auto split = OccupancyMap::from_matrix(cells, 0.1, 0.0, 0.0);
  try {
    plan_trajectory(split, {1.0, 2.0, 0.0}, {{5.0, 2.0}});
    FAIL() << "expected PlanningError";
  } catch (const PlanningError& e) {
    EXPECT_NE(std::string(e.what()).find("unreachable"), std::string::npos) << e.what();
  }
}

// The global-planner seam: every registered planner passes one contract on the paper room, alone
// and inside plan_trajectory.
TEST(GlobalPlannerRegistry, NamesTheKnownPlanners) {
  const auto names = global_planners();
  ASSERT_GE(names.size(), 2u);
  EXPECT_EQ(names.front(), "astar");
  for (const auto& n : names) EXPECT_EQ(global_planner(n).name(), n);
  EXPECT_THROW(global_planner("dijkstra"), std::invalid_argument);
  PlanningConfig cfg;
  cfg.global_planner = "dijkstra";
  try {
    plan_trajectory(room(), Eigen::Vector3d(-7.5, -3.5, 0.0), {{7.5, 3.0}}, cfg);
    FAIL() << "an unknown planner must be a PlanningError";
  } catch (const PlanningError& e) {
    EXPECT_NE(std::string(e.what()).find("rrt-connect"), std::string::npos) << e.what();
  }
}

class GlobalPlannerContract : public ::testing::TestWithParam<std::string> {};

TEST_P(GlobalPlannerContract, CollisionFreeNearShortestAndFailsOnUnreachable) {
  const auto map = room();
  PlanningConfig cfg;
  cfg.global_planner = GetParam();
  const auto inflated = map.inflated(cfg.robot_radius);
  const auto& planner = global_planner(GetParam());
  for (const auto& [a, b] : std::vector<std::pair<Eigen::Vector2d, Eigen::Vector2d>>{
           {{-7.5, -3.5}, {7.5, 3.0}}, {{-4.0, -1.0}, {3.5, 3.6}}, {{5.0, 0.5}, {-7.0, 3.0}}}) {
    double grid_len = 0;
    astar_grid_path(inflated, a, b, &grid_len);
    const auto p = planner.plan(inflated, a, b, cfg);
    ASSERT_GE(p.size(), 2u);
    EXPECT_LT((p.front() - a).norm(), 0.1) << GetParam();
    EXPECT_LT((p.back() - b).norm(), 0.1) << GetParam();
    Eigen::MatrixX2d xy(static_cast<Eigen::Index>(p.size()), 2);
    double len = 0;
    for (std::size_t i = 0; i < p.size(); ++i) {
      xy.row(static_cast<Eigen::Index>(i)) = p[i].transpose();
      if (i) len += (p[i] - p[i - 1]).norm();
    }
    EXPECT_TRUE(path_is_free(inflated, xy)) << GetParam();
    EXPECT_GE(len, (b - a).norm() - 1e-9);
    EXPECT_LE(len, 1.10 * grid_len) << GetParam();
  }
  // A goal in a walled-off pocket: a PlanningError, not a path through the wall.
  std::vector<std::int8_t> cells = map.cells();
  for (int iy = 0; iy < map.height(); ++iy) cells[static_cast<std::size_t>(iy) * map.width() + map.cell_x(0.0)] = OccupancyMap::kOccupied;
  const OccupancyMap walled(map.width(), map.height(), map.resolution(), map.origin_x(), map.origin_y(), cells);
  EXPECT_THROW(planner.plan(walled.inflated(cfg.robot_radius), {-7.5, -3.5}, {7.5, 3.0}, cfg), PlanningError);
  const auto tr = plan_trajectory(map, Eigen::Vector3d(-7.0, -3.5, 0.0), {{-1.5, -2.5}, {5.0, 0.5}, {0.0, 3.0}}, cfg);
  check_trajectory(map, tr, cfg, GetParam().c_str(), 1.10);
}

INSTANTIATE_TEST_SUITE_P(Registered, GlobalPlannerContract, ::testing::ValuesIn(global_planners()),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (auto& ch : n)
                             if (ch == '-') ch = '_';
                           return n;
                         });
