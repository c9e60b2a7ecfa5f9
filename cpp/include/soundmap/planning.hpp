// Path planning and path following (paper IV-B, after Kelly & Nagy's reactive trajectory
// generation): a shortest 2-D A* path on the robot-radius-inflated grid (implicit-grid A*,
// 8-connected), shortened by OMPL's PathSimplifier with an OMPL state-validity checker on the same
// grid, subgoals ~5 m along it, and between subgoals local trajectories whose curvature is a
// fourth-order (or, as fallback, cubic) polynomial of arc length, kappa(s), solved by Newton
// shooting on the end pose. Curvature is continuous by construction (each segment starts with the
// previous segment's end curvature). A velocity profile under v_max / omega_max (paper VI-A:
// 1.1 m/s, 1.3 rad/s, mean 0.4 m/s) is then sampled at a fixed rate.
#pragma once

#include <Eigen/Core>
#include <stdexcept>
#include <string>
#include <vector>

#include "soundmap/occupancy_map.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// A* path and curvature-polynomial trajectories (paper IV-B, VI-A).
#define SOUNDMAP_PLANNING_PARAMS(X)                                                              \
  X(double, robot_radius, 0.3, "", "m", 0.0, kInf, "obstacle inflation")                       \
  X(double, subgoal_distance, 5.0, "", "m", 0.0, kInf, "along the global path (paper IV-B)")   \
  X(double, min_subgoal_distance, 0.4, "", "m", 0.0, kInf,                                     \
    "subgoals are pulled in (halved) down to this on collision")                               \
  X(double, mean_speed, 0.4, "", "m/s", 0.0, kInf, "target average (paper VI-A)")              \
  X(double, max_speed, 1.1, "", "m/s", 0.0, kInf, "speed limit (paper VI-A)")                  \
  X(double, max_angular_speed, 1.3, "", "rad/s", 0.0, kInf, "turn-rate limit (paper VI-A)")    \
  X(double, max_accel, 0.5, "", "m/s^2", 0.0, kInf, "along the path")                          \
  X(double, max_curvature_rate, 1.0, "", "1/(m s)", 0.0, kInf,                                 \
    "|d kappa / dt| = v |d kappa / ds|: the steering-rate limit")                              \
  X(double, max_angular_accel, 1.5, "", "rad/s^2", 0.0, kInf, "of the in-place turn at the start") \
  X(double, spin_threshold_deg, 45.0, "", "deg", 0.0, 360.0,                                   \
    "turn in place first if the start heading is off by more")                                 \
  X(double, stop_turn_deg, 100.0, "", "deg", 0.0, 360.0,                                       \
    "stop and turn in place at a goal where the path turns more")                              \
  X(double, rate_hz, 20.0, "", "Hz", 0.0, kInf, "trajectory sample rate")                      \
  X(double, path_clearance, 0.2, "", "m", 0.0, kInf,                                           \
    "extra margin of the followed global path (room to round corners)")                        \
  X(bool, ompl_simplify, true, "", "", -kInf, kInf, "shorten the A* path with OMPL's PathSimplifier") \
  X(unsigned, seed, 0, "", "", 0.0, 4294967295.0,                                              \
    "OMPL's RNG seed (only the first seed in a process counts)")                               \
  X(std::string, global_planner, "astar", "", "", -kInf, kInf,                                 \
    "the global planner (soundmap._robot.global_planners()): \"astar\" (grid A* + OMPL "        \
    "PathSimplifier) or \"rrt-connect\" (OMPL RRTConnect + simplifyMax)")                      \
  X(double, planner_time_limit, 1.0, "", "s", 0.0, kInf, "per leg for sampling planners (rrt-connect)")

struct PlanningConfig {
  SOUNDMAP_PARAMS(PlanningConfig, SOUNDMAP_PLANNING_PARAMS)
};

/// A planning failure the user can fix (start/goal in an obstacle, unreachable goal).
class PlanningError : public std::runtime_error {
 public:
  /// What went wrong, for callers that react to it (nothing matches message text).
  enum class Code {
    invalid_config,   ///< a PlanningConfig value, an unknown planner, no goals, a non-finite start
    start_blocked,    ///< the start is in an obstacle, off the map or within the robot radius
    goal_blocked,     ///< a goal is in an obstacle or off the map
    unreachable,      ///< no free corridor to a goal on the inflated map
    no_path,          ///< a sampling planner found no path in its time
    no_curvature,     ///< no collision-free curvature polynomial (the corridor is too tight)
  };
  explicit PlanningError(const std::string& what, Code code = Code::invalid_config)
      : std::runtime_error(what), code_(code) {}
  Code code() const { return code_; }

 private:
  Code code_;
};

/// Timed poses along the planned motion (paper IV-B), plus the global path it follows.
#define SOUNDMAP_TRAJECTORY_FIELDS(X)                                                          \
  X(Eigen::VectorXd, t, {}, "s")                                                               \
  X(Eigen::VectorXd, x, {}, "m, map frame")                                                    \
  X(Eigen::VectorXd, y, {}, "m, map frame")                                                    \
  X(Eigen::VectorXd, theta, {}, "rad")                                                         \
  X(Eigen::VectorXd, v, {}, "m/s")                                                             \
  X(Eigen::VectorXd, omega, {}, "rad/s")                                                       \
  X(Eigen::VectorXd, kappa, {}, "curvature, 1/m")                                              \
  X(Eigen::MatrixX2d, grid_path, {}, "A* cell-centre path (all legs)")                         \
  X(Eigen::MatrixX2d, path, {}, "OMPL-simplified global path")                                 \
  X(Eigen::MatrixX3d, subgoals, {}, "subgoal poses (x, y, theta) the polynomials meet")        \
  X(double, grid_path_length, 0,                                                               \
    "m, 8-connected A* length on the radius-inflated map "                                     \
    "(shortest grid path)")                                                                    \
  X(double, length, 0, "m, arc length of the trajectory")                                      \
  X(double, spin_duration, 0,                                                                  \
    "s of in-place turning (start, sharp goals; v = 0, kappa := "                              \
    "0)")

struct Trajectory {
  SOUNDMAP_FIELDS(Trajectory, SOUNDMAP_TRAJECTORY_FIELDS)
};

/// 8-connected A* (implicit grid, binary heap, Euclidean heuristic, no corner cutting) between the
/// cells of two points on a grid whose free cells are traversable. Throws PlanningError.
std::vector<Eigen::Vector2d> astar_grid_path(const OccupancyMap& inflated, const Eigen::Vector2d& start,
                                             const Eigen::Vector2d& goal, double* length = nullptr);

/// OMPL PathSimplifier (reduceVertices + shortcutPath) with a grid validity checker.
std::vector<Eigen::Vector2d> ompl_simplify(const OccupancyMap& inflated, const std::vector<Eigen::Vector2d>& path,
                                           unsigned seed = 0);

/// Alternative global planner: OMPL RRTConnect + PathSimplifier::simplifyMax. Throws PlanningError.
std::vector<Eigen::Vector2d> ompl_rrt_connect(const OccupancyMap& inflated, const Eigen::Vector2d& start,
                                              const Eigen::Vector2d& goal, double time_limit = 1.0,
                                              unsigned seed = 0);

/// The global-planner seam (in the spirit of OMPL's Planner / planner allocators): a
/// collision-free polyline from start to goal on the robot-radius-inflated grid. Stateless,
/// chosen by PlanningConfig::global_planner:
///   "astar"        8-connected grid A* (the shortest grid path), then OMPL's
///                  PathSimplifier (if ompl_simplify) -- the default;
///   "rrt-connect"  OMPL RRTConnect within planner_time_limit, then simplifyMax.
/// To add one: derive, add it to the table in planning.cpp; tests/cpp/test_planning.cpp runs every
/// registered planner through the same contract. Throws PlanningError.
class GlobalPlanner {
 public:
  virtual ~GlobalPlanner() = default;
  virtual const char* name() const = 0;
  virtual std::vector<Eigen::Vector2d> plan(const OccupancyMap& inflated, const Eigen::Vector2d& start,
                                            const Eigen::Vector2d& goal, const PlanningConfig& config) const = 0;
};

/// The registered planner of this name; std::invalid_argument naming the known ones otherwise.
const GlobalPlanner& global_planner(const std::string& name);
/// Names of every registered planner, the default ("astar") first.
std::vector<std::string> global_planners();

/// Is every point of the polyline (checked every quarter cell) in free space of `inflated`?
bool path_is_free(const OccupancyMap& inflated, const Eigen::Ref<const Eigen::MatrixX2d>& xy);

/// A curvature-polynomial segment kappa(s) = sum_k coeffs[k] s^k on s in [0, length].
struct CurvaturePolynomial {
  Eigen::Vector3d start;            ///< x, y, theta
  std::vector<double> coeffs;
  double length = 0;
  double kappa(double s) const;
  /// Pose at arc length s (Simpson integration of cos/sin theta(s)); steps <= 0: heading only.
  Eigen::Vector3d pose(double s, int steps = 64) const;
};

/// Newton shooting for kappa(s) of degree `order` (3 or 4) from `start` with curvature kappa0
/// (and, for order 4, curvature rate dkappa0) to `goal` (x, y, theta) with end curvature kappa_f.
/// Returns false if it does not converge to 1 mm / 0.01 deg.
bool solve_curvature_polynomial(const Eigen::Vector3d& start, double kappa0, double dkappa0,
                                const Eigen::Vector3d& goal, double kappa_f, int order,
                                CurvaturePolynomial& out);

/// The whole chain: inflate, A* per leg, OMPL simplification, subgoals, curvature polynomials,
/// velocity profile, sampling. start = (x, y, theta); goals visited in order.
Trajectory plan_trajectory(const OccupancyMap& map, const Eigen::Vector3d& start,
                           const std::vector<Eigen::Vector2d>& goals, const PlanningConfig& config = {});

}  // namespace soundmap
