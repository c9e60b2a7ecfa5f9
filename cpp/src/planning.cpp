#include "soundmap/planning.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <queue>
#include <tuple>
#include <ompl/base/ScopedState.h>
#include <ompl/base/SpaceInformation.h>
#include <ompl/base/spaces/RealVectorStateSpace.h>
#include <ompl/geometric/PathGeometric.h>
#include <ompl/geometric/PathSimplifier.h>
#include <ompl/geometric/SimpleSetup.h>
#include <ompl/geometric/planners/rrt/RRTConnect.h>
#include <ompl/util/Console.h>
#include <ompl/util/RandomNumbers.h>
#include <sstream>

#include "soundmap/constants.hpp"
#include "soundmap/registry.hpp"

namespace soundmap {
namespace {

double wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

std::string fmt(const Eigen::Vector2d& p) {
  std::ostringstream os;
  os.precision(3);
  os << "(" << p.x() << ", " << p.y() << ")";
  return os.str();
}


std::shared_ptr<ompl::base::SpaceInformation> make_si(const OccupancyMap& inflated) {
  auto space = std::make_shared<ompl::base::RealVectorStateSpace>(2);
  ompl::base::RealVectorBounds b(2);
  b.setLow(0, inflated.origin_x());
  b.setHigh(0, inflated.x_max());
  b.setLow(1, inflated.origin_y());
  b.setHigh(1, inflated.y_max());
  space->setBounds(b);
  auto si = std::make_shared<ompl::base::SpaceInformation>(space);
  const OccupancyMap* m = &inflated;
  si->setStateValidityChecker([m](const ompl::base::State* s) {
    const auto* v = s->as<ompl::base::RealVectorStateSpace::StateType>();
    return m->is_free_point(v->values[0], v->values[1]);
  });
  // Motions are checked every quarter cell (fraction of the space's extent).
  si->setStateValidityCheckingResolution(0.25 * inflated.resolution() / space->getMaximumExtent());
  si->setup();
  return si;
}

void seed_ompl(unsigned seed) {
  static bool seeded = false;  // OMPL accepts one seed per process, before any sampler exists
  if (!seeded) {
    ompl::RNG::setSeed(seed + 1);
    ompl::msg::setLogLevel(ompl::msg::LOG_WARN);
    seeded = true;
  }
}

double polyline_length(const std::vector<Eigen::Vector2d>& p) {
  double l = 0;
  for (std::size_t i = 1; i < p.size(); ++i) l += (p[i] - p[i - 1]).norm();
  return l;
}

}  // namespace

namespace {
// Every cell the segment a-b touches is free (a grid traversal, Amanatides & Woo 1987). Samples
// along a chord missed the corner of a cell that a chord between two free 1-cm path samples
// grazed, and the trajectory sampled at 20 Hz on that chord then lay in it.
bool segment_is_free(const OccupancyMap& m, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  int ix = m.cell_x(a.x()), iy = m.cell_y(a.y());
  const int gx = m.cell_x(b.x()), gy = m.cell_y(b.y());
  if (!m.is_free(ix, iy)) return false;
  const double r = m.resolution(), dx = b.x() - a.x(), dy = b.y() - a.y();
  const int sx = dx > 0 ? 1 : -1, sy = dy > 0 ? 1 : -1;
  const double inf = std::numeric_limits<double>::infinity();
  // Parameter t in [0, 1] along a-b at the next vertical / horizontal cell border, and its step.
  const double bx = m.origin_x() + (ix + (sx > 0 ? 1 : 0)) * r, by = m.origin_y() + (iy + (sy > 0 ? 1 : 0)) * r;
  double tx = dx != 0.0 ? (bx - a.x()) / dx : inf, ty = dy != 0.0 ? (by - a.y()) / dy : inf;
  const double ddx = dx != 0.0 ? r / std::abs(dx) : inf, ddy = dy != 0.0 ? r / std::abs(dy) : inf;
  for (int guard = 0; (ix != gx || iy != gy) && guard < 1000000; ++guard) {
    if (tx > 1.0 && ty > 1.0) break;
    if (std::abs(tx - ty) < 1e-12) {  // through a cell corner: both neighbours are touched
      if (!m.is_free(ix + sx, iy) || !m.is_free(ix, iy + sy)) return false;
      ix += sx;
      iy += sy;
      tx += ddx;
      ty += ddy;
    } else if (tx < ty) {
      ix += sx;
      tx += ddx;
    } else {
      iy += sy;
      ty += ddy;
    }
    if (!m.is_free(ix, iy)) return false;
  }
  return m.is_free(gx, gy);
}
}  // namespace

bool path_is_free(const OccupancyMap& inflated, const Eigen::Ref<const Eigen::MatrixX2d>& xy) {
  if (xy.rows() == 1) return inflated.is_free_point(xy(0, 0), xy(0, 1));
  // Each segment's walk covers its two end cells: every point is checked there.
  for (Eigen::Index i = 1; i < xy.rows(); ++i) {
    if (!segment_is_free(inflated, xy.row(i - 1).transpose(), xy.row(i).transpose())) return false;
  }
  return true;
}

std::vector<Eigen::Vector2d> astar_grid_path(const OccupancyMap& m, const Eigen::Vector2d& start,
                                             const Eigen::Vector2d& goal, double* length) {
  const int W = m.width(), H = m.height();
  const int sx = m.cell_x(start.x()), sy = m.cell_y(start.y());
  const int gx = m.cell_x(goal.x()), gy = m.cell_y(goal.y());
  if (!m.is_free(sx, sy)) throw PlanningError("start " + fmt(start) + " is inside an obstacle (or within the robot radius of one, or off the map)", PlanningError::Code::start_blocked);
  if (!m.is_free(gx, gy)) throw PlanningError("goal " + fmt(goal) + " is inside an obstacle (or within the robot radius of one, or off the map); move it into free space", PlanningError::Code::goal_blocked);
  // A* on the implicit 8-connected grid: a flat cost array and a binary heap, no graph is
  // built (building one per call was most of a plan's time). Diagonals only when both side
  // cells are free: the robot may not cut an obstacle corner. The Euclidean heuristic is
  // consistent for these step costs, so the first pop of the goal is a shortest path.
  const std::size_t n = static_cast<std::size_t>(W) * H;
  const auto idx = [W](int x, int y) { return static_cast<std::size_t>(y) * W + x; };
  const double r = m.resolution(), rd = r * std::sqrt(2.0);
  const auto heuristic = [&](int x, int y) { return r * std::hypot(x - gx, y - gy); };
  const std::size_t s = idx(sx, sy), t = idx(gx, gy);
  std::vector<double> dist(n, std::numeric_limits<double>::infinity());
  std::vector<std::size_t> pred(n, n);
  std::vector<char> closed(n, 0);
  // (f, -g, cell): among equal f, the deeper node first; then the lower cell index
  using Entry = std::tuple<double, double, std::size_t>;
  std::priority_queue<Entry, std::vector<Entry>, std::greater<Entry>> open;
  dist[s] = 0;
  pred[s] = s;
  open.emplace(heuristic(sx, sy), -0.0, s);
  bool found = false;
  static constexpr int kDx[8] = {1, -1, 0, 0, 1, 1, -1, -1};
  static constexpr int kDy[8] = {0, 0, 1, -1, 1, -1, 1, -1};
  while (!open.empty()) {
    const std::size_t u = std::get<2>(open.top());
    open.pop();
    if (closed[u]) continue;
    closed[u] = 1;
    if (u == t) {
      found = true;
      break;
    }
    const int ux = static_cast<int>(u % W), uy = static_cast<int>(u / W);
    for (int k = 0; k < 8; ++k) {
      const int vx = ux + kDx[k], vy = uy + kDy[k];
      if (!m.is_free(vx, vy)) continue;
      if (k >= 4 && !(m.is_free(vx, uy) && m.is_free(ux, vy))) continue;
      const std::size_t v = idx(vx, vy);
      const double g = dist[u] + (k >= 4 ? rd : r);
      if (closed[v] || g >= dist[v]) continue;
      dist[v] = g;
      pred[v] = u;
      open.emplace(g + heuristic(vx, vy), -g, v);
    }
  }
  if (!found) throw PlanningError("goal " + fmt(goal) + " is unreachable from " + fmt(start) + " for a robot of this radius (no free corridor on the inflated map)", PlanningError::Code::unreachable);
  std::vector<Eigen::Vector2d> path;
  for (std::size_t v = t;; v = pred[v]) {
    path.push_back(m.cell_centre(static_cast<int>(v % W), static_cast<int>(v / W)));
    if (v == s) break;
  }
  std::reverse(path.begin(), path.end());
  if (length) *length = dist[t];
  // The exact start/goal points replace the first/last cell centres.
  path.front() = start;
  path.back() = goal;
  if (path.size() == 1) path.push_back(goal);
  return path;
}

std::vector<Eigen::Vector2d> ompl_simplify(const OccupancyMap& inflated, const std::vector<Eigen::Vector2d>& path,
                                           unsigned seed) {
  if (path.size() < 3) return path;
  seed_ompl(seed);
  auto si = make_si(inflated);
  ompl::geometric::PathGeometric pg(si);
  ompl::base::ScopedState<ompl::base::RealVectorStateSpace> st(si->getStateSpace());
  for (const auto& p : path) {
    st[0] = p.x();
    st[1] = p.y();
    pg.append(st.get());
  }
  ompl::geometric::PathSimplifier ps(si);
  ps.reduceVertices(pg);
  ps.shortcutPath(pg);
  ps.reduceVertices(pg);
  std::vector<Eigen::Vector2d> out;
  for (std::size_t i = 0; i < pg.getStateCount(); ++i) {
    const auto* v = pg.getState(i)->as<ompl::base::RealVectorStateSpace::StateType>();
    out.emplace_back(v->values[0], v->values[1]);
  }
  Eigen::MatrixX2d xy(static_cast<Eigen::Index>(out.size()), 2);
  for (std::size_t i = 0; i < out.size(); ++i) xy.row(static_cast<Eigen::Index>(i)) = out[i].transpose();
  // Keep OMPL's result only if it is collision-free at our quarter-cell check and not longer.
  if (!path_is_free(inflated, xy) || polyline_length(out) > polyline_length(path)) return path;
  return out;
}

std::vector<Eigen::Vector2d> ompl_rrt_connect(const OccupancyMap& inflated, const Eigen::Vector2d& start,
                                              const Eigen::Vector2d& goal, double time_limit, unsigned seed) {
  if (!inflated.is_free_point(start.x(), start.y())) throw PlanningError("start " + fmt(start) + " is inside an obstacle", PlanningError::Code::start_blocked);
  if (!inflated.is_free_point(goal.x(), goal.y())) throw PlanningError("goal " + fmt(goal) + " is inside an obstacle", PlanningError::Code::goal_blocked);
  seed_ompl(seed);
  auto si = make_si(inflated);
  ompl::geometric::SimpleSetup ss(si);
  ompl::base::ScopedState<ompl::base::RealVectorStateSpace> a(si->getStateSpace()), b(si->getStateSpace());
  a[0] = start.x();
  a[1] = start.y();
  b[0] = goal.x();
  b[1] = goal.y();
  ss.setStartAndGoalStates(a, b);
  ss.setPlanner(std::make_shared<ompl::geometric::RRTConnect>(si));
  if (ss.solve(time_limit) != ompl::base::PlannerStatus::EXACT_SOLUTION)
    throw PlanningError("OMPL RRTConnect found no path to goal " + fmt(goal), PlanningError::Code::no_path);
  auto& pg = ss.getSolutionPath();
  ompl::geometric::PathSimplifier ps(si);
  ps.simplifyMax(pg);
  std::vector<Eigen::Vector2d> out;
  for (std::size_t i = 0; i < pg.getStateCount(); ++i) {
    const auto* v = pg.getState(i)->as<ompl::base::RealVectorStateSpace::StateType>();
    out.emplace_back(v->values[0], v->values[1]);
  }
  return out;
}

namespace {

class AstarPlanner final : public GlobalPlanner {
 public:
  const char* name() const override { return "astar"; }
  std::vector<Eigen::Vector2d> plan(const OccupancyMap& inflated, const Eigen::Vector2d& start,
                                    const Eigen::Vector2d& goal, const PlanningConfig& c) const override {
    auto path = astar_grid_path(inflated, start, goal);
    return c.ompl_simplify ? ompl_simplify(inflated, path, c.seed) : path;
  }
};

class RrtConnectPlanner final : public GlobalPlanner {
 public:
  const char* name() const override { return "rrt-connect"; }
  std::vector<Eigen::Vector2d> plan(const OccupancyMap& inflated, const Eigen::Vector2d& start,
                                    const Eigen::Vector2d& goal, const PlanningConfig& c) const override {
    return ompl_rrt_connect(inflated, start, goal, c.planner_time_limit, c.seed);
  }
};

const AstarPlanner kAstar;
const RrtConnectPlanner kRrtConnect;
const GlobalPlanner* const kPlanners[] = {&kAstar, &kRrtConnect};

}  // namespace

const GlobalPlanner& global_planner(const std::string& name) {
  return find_by_name(kPlanners, name, "global planner");
}

std::vector<std::string> global_planners() { return names_of(kPlanners); }

double CurvaturePolynomial::kappa(double s) const {
  double k = 0;
  for (std::size_t i = coeffs.size(); i-- > 0;) k = k * s + coeffs[i];
  return k;
}

Eigen::Vector3d CurvaturePolynomial::pose(double s, int steps) const {
  // theta(s) = theta0 + sum c_k s^(k+1)/(k+1); x, y by composite Simpson.
  auto theta = [&](double u) {
    double th = 0;
    for (std::size_t i = coeffs.size(); i-- > 0;) th = th * u + coeffs[i] / static_cast<double>(i + 1);
    return start.z() + th * u;
  };
  if (steps <= 0) return {start.x(), start.y(), theta(s)};  // heading only
  const int n = std::max(2, steps + (steps % 2));
  const double h = s / n;
  double sx = 0, sy = 0;
  for (int i = 0; i <= n; ++i) {
    const double w = (i == 0 || i == n) ? 1.0 : (i % 2 ? 4.0 : 2.0);
    const double th = theta(i * h);
    sx += w * std::cos(th);
    sy += w * std::sin(th);
  }
  return {start.x() + sx * h / 3.0, start.y() + sy * h / 3.0, theta(s)};
}

bool solve_curvature_polynomial(const Eigen::Vector3d& start, double kappa0, double dkappa0,
                                const Eigen::Vector3d& goal, double kappa_f, int order,
                                CurvaturePolynomial& out) {
  // Unknowns p = 3 free coefficients + length; order 3: (b, c, d), order 4: (c, d, e) with
  // b = dkappa0 fixed (continuous curvature rate). Residual: end pose and end curvature.
  const Eigen::Vector2d dp = goal.head<2>() - start.head<2>();
  const double chord = dp.norm();
  if (chord < 1e-6) return false;
  const double dth = wrap(goal.z() - start.z());
  auto make = [&](const Eigen::Vector4d& p) {
    CurvaturePolynomial c;
    c.start = start;
    c.length = p[3];
    if (order == 4) c.coeffs = {kappa0, dkappa0, p[0], p[1], p[2]};
    else c.coeffs = {kappa0, p[0], p[1], p[2]};
    return c;
  };
  auto residual = [&](const Eigen::Vector4d& p) {
    const auto c = make(p);
    const Eigen::Vector3d e = c.pose(p[3], 48);
    return Eigen::Vector4d(e.x() - goal.x(), e.y() - goal.y(), wrap(e.z() - goal.z()), c.kappa(p[3]) - kappa_f);
  };
  // Initial guess (Nagy & Kelly): length from chord and heading change, a linear curvature ramp.
  const double ang = std::atan2(dp.y(), dp.x());
  const double dphi = std::abs(wrap(ang - start.z())) + std::abs(wrap(goal.z() - ang));
  for (const double stretch : {1.0, 1.3, 0.85, 1.7, 2.2}) {
    Eigen::Vector4d p(0, 0, 0, stretch * chord * (1.0 + dphi * dphi / 5.0));
    const double L0 = p[3];
    // Linear curvature ramp meeting the heading change: b = 2 (dth - kappa0 L) / L^2.
    if (order == 3) p[0] = 2.0 * (dth - kappa0 * L0) / (L0 * L0);
    else p[0] = 3.0 * (dth - kappa0 * L0 - 0.5 * dkappa0 * L0 * L0) / (L0 * L0 * L0);
    Eigen::Vector4d r = residual(p);
    for (int it = 0; it < 60; ++it) {
      if (r.head<2>().norm() < 1e-3 && std::abs(r[2]) < 1.7e-4 && std::abs(r[3]) < 1e-3) {
        out = make(p);
        return out.length > 0;
      }
      Eigen::Matrix4d J;
      for (int j = 0; j < 4; ++j) {
        const double h = j == 3 ? 1e-6 * std::max(1.0, p[3]) : 1e-7 * std::max(1.0, std::abs(p[j]));
        Eigen::Vector4d q = p;
        q[j] += h;
        J.col(j) = (residual(q) - r) / h;
      }
      const Eigen::Vector4d step = J.fullPivLu().solve(-r);
      if (!step.allFinite()) break;
      // Damped step: halve until the residual shrinks and the length stays plausible.
      double lam = 1.0;
      bool ok = false;
      for (int k = 0; k < 12; ++k, lam *= 0.5) {
        const Eigen::Vector4d q = p + lam * step;
        if (q[3] <= 0.05 * chord || q[3] > 4.0 * chord + 2.0) continue;
        const Eigen::Vector4d rq = residual(q);
        if (rq.norm() < r.norm()) {
          p = q;
          r = rq;
          ok = true;
          break;
        }
      }
      if (!ok) break;
    }
  }
  return false;
}

namespace {
Trajectory plan_once(const OccupancyMap& map, const Eigen::Vector3d& start,
                     const std::vector<Eigen::Vector2d>& goals, const PlanningConfig& cfg);
}  // namespace

Trajectory plan_trajectory(const OccupancyMap& map, const Eigen::Vector3d& start,
                           const std::vector<Eigen::Vector2d>& goals, const PlanningConfig& cfg) {
  // The corridor margin trades length for smoothness; try a few and keep the first plan that is
  // both short (<= 5% over the grid path) and gentle (|kappa| <= 2.5 1/m), else the gentlest.
  Trajectory best;
  double best_k = 1e18;
  std::string last_error;
  for (const double clearance : {cfg.path_clearance, 0.5 * cfg.path_clearance, 0.0}) {
    PlanningConfig c = cfg;
    c.path_clearance = clearance;
    Trajectory tr;
    try {
      tr = plan_once(map, start, goals, c);
    } catch (const PlanningError& e) {
      if (e.code() != PlanningError::Code::no_curvature) throw;
      last_error = e.what();
      continue;
    }
    const double k = tr.kappa.cwiseAbs().maxCoeff();
    if (k <= 2.5 && tr.length <= 1.05 * tr.grid_path_length) return tr;
    const double score = k + (tr.length > 1.05 * tr.grid_path_length ? 2.5 : 0.0);
    if (score < best_k) {
      best_k = score;
      best = std::move(tr);
    }
    if (cfg.path_clearance <= 0) break;
  }
  if (best.t.size() == 0) throw PlanningError(last_error, PlanningError::Code::no_curvature);
  return best;
}

namespace {
// The plain results of the sections of plan_once.
struct GlobalPath {
  std::vector<Eigen::Vector2d> grid;  ///< A* cell-centre path, all legs
  std::vector<Eigen::Vector2d> path;  ///< the path to follow
  std::vector<double> goal_s;         ///< arc position of each goal along `path`
  double grid_length = 0;             ///< m, the radius-only A* length (the reference)
};
struct Spin {
  std::size_t at;   ///< dense sample index where the robot stands
  double angle;     ///< signed turn (rad)
  double duration;  ///< s
};
struct DriveCurve {
  std::vector<Eigen::Vector4d> dense;  ///< x, y, theta, kappa every ~1 cm of arc
  std::vector<Spin> spins;
  std::vector<Eigen::Vector3d> subgoals;
};
struct SpeedProfile {
  std::vector<double> sarc;  ///< arc length at each dense sample
  std::vector<double> v;     ///< speed at each dense sample
  double length = 0;         ///< m
  double spin_time = 0;      ///< s of in-place turning
};

// An in-place turn of `ang` rad at max_angular_speed / max_angular_accel: its duration, and its
// trapezoidal rate profile -> (angle, rate) at time t into it.
double spin_time(const PlanningConfig& cfg, double ang) {
  const double w_max = cfg.max_angular_speed, alpha = cfg.max_angular_accel;
  const double a = std::abs(ang);
  return a >= w_max * w_max / alpha ? a / w_max + w_max / alpha : 2.0 * std::sqrt(a / alpha);
}
std::pair<double, double> spin_state(const PlanningConfig& cfg, const Spin& sp, double t) {
  const double w_max = cfg.max_angular_speed, alpha = cfg.max_angular_accel;
  const double tr_ = std::min(w_max / alpha, 0.5 * sp.duration), wp = alpha * tr_;
  double a, w;
  if (t < tr_) { a = 0.5 * alpha * t * t; w = alpha * t; }
  else if (t < sp.duration - tr_) { a = 0.5 * alpha * tr_ * tr_ + wp * (t - tr_); w = wp; }
  else { const double u = std::max(0.0, sp.duration - t); a = std::abs(sp.angle) - 0.5 * alpha * u * u; w = alpha * u; }
  return {sp.angle >= 0 ? a : -a, sp.angle >= 0 ? w : -w};
}

// 1. The global path: the grid A* per leg (the shortest length, the reference), and the path to
// follow from the chosen planner, with path_clearance of extra margin where the map allows it.
GlobalPath plan_global_path(const OccupancyMap& map, const OccupancyMap& inflated, const Eigen::Vector3d& start,
                            const std::vector<Eigen::Vector2d>& goals, const PlanningConfig& cfg,
                            const GlobalPlanner& planner) {
  GlobalPath gp;
  // Global path: A* per leg, OMPL shortcut per leg (goals stay vertices).
  auto& grid_all = gp.grid;
  auto& path = gp.path;
  auto& goal_s = gp.goal_s;
  Eigen::Vector2d from = start.head<2>();
  // The path to follow is planned with path_clearance of extra margin where the map allows it:
  // simplified paths graze the inflated obstacles at their corners, and a continuous-curvature
  // curve rounding such a corner would cut into the obstacle. Narrow passages fall back to the
  // plain robot-radius map. The reference (shortest) length is always the radius-only A*.
  const OccupancyMap padded = map.inflated(cfg.robot_radius + std::max(0.0, cfg.path_clearance));
  for (const auto& g : goals) {
    double len = 0;
    auto leg = astar_grid_path(inflated, from, g, &len);
    gp.grid_length += len;
    grid_all.insert(grid_all.end(), leg.begin() + (grid_all.empty() ? 0 : 1), leg.end());
    const OccupancyMap* follow = &inflated;
    if (&planner != &global_planner("astar")) {
      // Another planner: the path to follow from it, with the extra clearance where it finds one.
      try {
        leg = planner.plan(cfg.path_clearance > 0 ? padded : inflated, from, g, cfg);
      } catch (const PlanningError&) {
        leg = planner.plan(inflated, from, g, cfg);
      }
      path.insert(path.end(), leg.begin() + (path.empty() ? 0 : 1), leg.end());
      goal_s.push_back(polyline_length(path));
      from = g;
      continue;
    }
    if (cfg.path_clearance > 0) {
      try {
        double padded_len = 0;
        auto alt = astar_grid_path(padded, from, g, &padded_len);
        if (padded_len <= 1.1 * len) {
          leg = std::move(alt);
          follow = &padded;
        }
      } catch (const PlanningError&) {
        // start/goal/corridor within the extra margin: follow the radius-only path
      }
    }
    if (cfg.ompl_simplify) leg = ompl_simplify(*follow, leg, cfg.seed);
    path.insert(path.end(), leg.begin() + (path.empty() ? 0 : 1), leg.end());
    goal_s.push_back(polyline_length(path));
    from = g;
  }
  return gp;
}

// 2. Subgoals on the path's straight edges and the curvature-polynomial segments between them
// (paper IV-B), with the in-place turns of a differential-drive robot.
DriveCurve follow_path(const GlobalPath& gp, const Eigen::Vector3d& start, const OccupancyMap& inflated,
                       const PlanningConfig& cfg, bool spin_first = false) {
  const auto& path = gp.path;
  const auto& goal_s = gp.goal_s;
  std::vector<double> cum(path.size(), 0.0);
  for (std::size_t i = 1; i < path.size(); ++i) cum[i] = cum[i - 1] + (path[i] - path[i - 1]).norm();
  const double L = cum.back();
  auto point_at = [&](double s) -> Eigen::Vector2d {
    s = std::clamp(s, 0.0, L);
    const auto it = std::upper_bound(cum.begin(), cum.end(), s);
    const std::size_t i = std::min<std::size_t>(path.size() - 1, std::max<std::size_t>(1, it - cum.begin()));
    const double seg = cum[i] - cum[i - 1];
    const double a = seg > 0 ? (s - cum[i - 1]) / seg : 0.0;
    return path[i - 1] + a * (path[i] - path[i - 1]);
  };
  // Subgoals sit on straight edges of the simplified path, at least `margin` from its corners,
  // with the edge's heading and zero curvature: each polynomial then takes a corner in one smooth
  // turn between two straight edges (no S-bends from subgoals placed on a corner).
  auto edge_of = [&](double s) {
    const auto it = std::upper_bound(cum.begin(), cum.end(), std::clamp(s, 0.0, L));
    return std::min<std::size_t>(path.size() - 1, std::max<std::size_t>(1, it - cum.begin()));
  };
  auto snap = [&](double s, double s_min) {
    const std::size_t i = edge_of(s);
    const double len = cum[i] - cum[i - 1], margin = std::min(0.6, 0.5 * len);
    if (i + 1 < path.size() && s > cum[i] - margin) s = cum[i] - margin;
    if (i > 1 && s < cum[i - 1] + margin) s = cum[i - 1] + margin;
    return std::max(s, s_min);
  };
  auto heading_at = [&](double s) {
    const std::size_t i = edge_of(s);
    const Eigen::Vector2d d = path[i] - path[i - 1];
    return std::atan2(d.y(), d.x());
  };

  // Local trajectories: dense samples (x, y, theta, kappa) every ~1 cm of arc.
  // A differential-drive robot (paper V-A: two drive wheels) turns in place (v = 0) where a curve
  // would be a loop: at the start when facing away from the path (toward the path 1 m ahead), and at
  // an intermediate goal where the path turns by more than stop_turn_deg. Curvature polynomials
  // start from the turned heading; curvature is 0 at the stops, so it stays continuous.
  std::vector<Spin> spins;
  auto direction_ahead = [&](const Eigen::Vector2d& from, double s_from, double fallback) {
    const Eigen::Vector2d d = point_at(std::min(s_from + 1.0, L)) - from;
    return d.norm() > 1e-6 ? std::atan2(d.y(), d.x()) : fallback;
  };
  Eigen::Vector3d cur = start;
  {
    const double turn = wrap(direction_ahead(start.head<2>(), 0.0, start.z()) - start.z());
    if (std::abs(turn) > (spin_first ? 1e-3 : cfg.spin_threshold_deg * kPi / 180.0)) {
      spins.push_back({0, turn, spin_time(cfg, turn)});
      cur.z() = wrap(start.z() + turn);
    }
  }
  std::vector<Eigen::Vector4d> dense;
  dense.emplace_back(cur.x(), cur.y(), cur.z(), 0.0);
  double kappa_cur = 0, dkappa_cur = 0, s_cur = 0;
  std::vector<Eigen::Vector3d> subgoals;
  std::size_t next_goal = 0;
  const double ds = 0.01;
  while (s_cur < L - 1e-6) {
    while (next_goal < goal_s.size() && goal_s[next_goal] <= s_cur + 1e-6) ++next_goal;
    const double s_stop = next_goal < goal_s.size() ? goal_s[next_goal] : L;
    // Candidate subgoal distances, longest first (paper IV-B: ~5 m); accept the first that is
    // collision-free with |kappa| <= 2.5 1/m, else the collision-free one with the least |kappa|.
    std::vector<double> Ds;
    for (double D = cfg.subgoal_distance; D >= cfg.min_subgoal_distance - 1e-9; D *= 0.75) Ds.push_back(D);
    struct Candidate {
      std::vector<Eigen::Vector4d> seg;
      Eigen::Vector3d goal;
      double s_g = 0, kmax = 1e18, dk_end = 0;
    } best;
    double tried_s_g = -1.0;
    for (const double D : Ds) {
      double s_g = s_cur + D >= s_stop - 1e-6 ? s_stop : snap(s_cur + D, s_cur + 0.5 * cfg.min_subgoal_distance);
      s_g = std::min(s_g, s_stop);
      // Near the end every D lands on the same subgoal: solving it again gives the same
      // polynomial, which cannot beat itself (a short plan used to solve it 7 times).
      if (s_g == tried_s_g) continue;
      tried_s_g = s_g;
      const Eigen::Vector2d pg = point_at(s_g);
      std::vector<double> headings{heading_at(s_g - 1e-9)};
      if (s_g >= s_stop - 1e-9 && s_stop < L - 1e-6) {
        // Intermediate goal: pass it along the bisector of the incoming and outgoing edges; on a
        // reversal (bisector undefined) try both sideways headings (a loop to either side).
        const double hin = heading_at(s_g - 1e-9), hout = heading_at(s_g + 1e-6);
        const Eigen::Vector2d u(std::cos(hin) + std::cos(hout), std::sin(hin) + std::sin(hout));
        if (std::abs(wrap(hout - hin)) > cfg.stop_turn_deg * kPi / 180.0) headings = {hin};  // stop, turn
        else if (u.norm() > 0.2) headings = {std::atan2(u.y(), u.x())};
        else headings = {wrap(hin + kPi / 2), wrap(hin - kPi / 2)};
      }
      for (const double hg : headings)
      for (int order : {4, 3}) {
        const Eigen::Vector3d goal(pg.x(), pg.y(), hg);
        CurvaturePolynomial poly;
        if (!solve_curvature_polynomial(cur, kappa_cur, dkappa_cur, goal, 0.0, order, poly)) continue;
        const int n = std::max(2, static_cast<int>(std::ceil(poly.length / ds)));
        std::vector<Eigen::Vector4d> seg;
        Eigen::MatrixX2d xy(n, 2);
        double kmax = 0;
        // March along the arc with the midpoint rule (theta(s) is exact), O(n) per segment.
        Eigen::Vector2d q = cur.head<2>();
        const double h = poly.length / n;
        for (int i = 1; i <= n; ++i) {
          const double s = h * i;
          const double th_mid = poly.pose(s - 0.5 * h, 0).z();
          q += h * Eigen::Vector2d(std::cos(th_mid), std::sin(th_mid));
          seg.emplace_back(q.x(), q.y(), poly.pose(s, 0).z(), poly.kappa(s));
          xy.row(i - 1) << q.x(), q.y();
          kmax = std::max(kmax, std::abs(poly.kappa(s)));
        }
        if (kmax >= best.kmax || !path_is_free(inflated, xy)) continue;
        double dk = 0;  // d kappa / ds at the segment end (continuity of curvature rate, quartic)
        for (std::size_t k = 1; k < poly.coeffs.size(); ++k)
          dk += static_cast<double>(k) * poly.coeffs[k] * std::pow(poly.length, static_cast<double>(k - 1));
        best = Candidate{std::move(seg), goal, s_g, kmax, dk};
      }
      if (best.kmax <= 2.5) break;
    }
    if (best.seg.empty())
      throw PlanningError("no collision-free curvature polynomial from " + fmt(cur.head<2>()) +
                          "; the corridor is too tight for this robot radius, or add intermediate goals", PlanningError::Code::no_curvature);
    dense.insert(dense.end(), best.seg.begin(), best.seg.end());
    cur = best.goal;
    kappa_cur = 0;
    dkappa_cur = best.dk_end;
    s_cur = best.s_g;
    subgoals.push_back(best.goal);
    if (s_cur >= s_stop - 1e-9 && s_stop < L - 1e-6) {
      const double hin = heading_at(s_cur - 1e-9), hout = heading_at(s_cur + 1e-6);
      if (std::abs(wrap(hout - hin)) > cfg.stop_turn_deg * kPi / 180.0) {
        const double turn = wrap(direction_ahead(cur.head<2>(), s_cur, hout) - cur.z());
        spins.push_back({dense.size() - 1, turn, spin_time(cfg, turn)});
        cur.z() = wrap(cur.z() + turn);
        dkappa_cur = 0;
        dense.emplace_back(cur.x(), cur.y(), cur.z(), 0.0);  // same spot, turned heading
      }
    }
  }
  return {std::move(dense), std::move(spins), std::move(subgoals)};
}

// 3. The velocity profile over arc length.
SpeedProfile velocity_profile(const DriveCurve& curve, const PlanningConfig& cfg) {
  const auto& dense = curve.dense;
  const auto& spins = curve.spins;
  SpeedProfile sp;
  // Velocity profile over arc length: v <= min(v_cruise, v_max, omega_max / |kappa|), accelerate
  // and brake at max_accel, start and stop at rest. v_cruise is bisected so that the average speed
  // equals mean_speed (paper VI-A: 0.4 m/s) when v_max allows it.
  const std::size_t N = dense.size();
  std::vector<double>& sarc = sp.sarc;
  sarc.assign(N, 0.0);
  for (std::size_t i = 1; i < N; ++i) sarc[i] = sarc[i - 1] + (dense[i].head<2>() - dense[i - 1].head<2>()).norm();
  sp.length = sarc.back();
  auto profile = [&](double v_cruise, std::vector<double>& v) {
    v.assign(N, 0.0);
    std::vector<double> dk(N, 0.0);  // |d kappa / ds| between dense samples
    for (std::size_t i = 1; i < N; ++i)
      dk[i] = sarc[i] > sarc[i - 1] ? std::abs(dense[i][3] - dense[i - 1][3]) / (sarc[i] - sarc[i - 1]) : 0.0;
    for (std::size_t i = 0; i < N; ++i) {
      // Worst curvature rate within +-3 samples, with a 10% margin for the time resampling.
      double dkds = 0;
      for (std::size_t j = i > 3 ? i - 3 : 0; j < std::min(N, i + 4); ++j) dkds = std::max(dkds, dk[j] / 0.9);
      v[i] = std::min({v_cruise, cfg.max_speed, cfg.max_angular_speed / std::max(1e-9, std::abs(dense[i][3])),
                       cfg.max_curvature_rate / std::max(1e-9, dkds)});
    }
    v.front() = v.back() = 0;
    for (const auto& sp : spins) v[sp.at] = 0;  // stand still while turning in place
    for (std::size_t i = 1; i < N; ++i) v[i] = std::min(v[i], std::sqrt(v[i - 1] * v[i - 1] + 2 * cfg.max_accel * (sarc[i] - sarc[i - 1])));
    for (std::size_t i = N - 1; i-- > 0;) v[i] = std::min(v[i], std::sqrt(v[i + 1] * v[i + 1] + 2 * cfg.max_accel * (sarc[i + 1] - sarc[i])));
    double T = 0;
    for (std::size_t i = 1; i < N; ++i) T += 2 * (sarc[i] - sarc[i - 1]) / std::max(1e-9, v[i] + v[i - 1]);
    return T;
  };
  std::vector<double>& v = sp.v;
  double lo = 1e-3, hi = cfg.max_speed;
  // The in-place turn counts in the average: the drive itself must make up for it.
  double& T_spin = sp.spin_time;
  for (const auto& sp : spins) T_spin += sp.duration;
  const double T_target = sp.length / cfg.mean_speed - T_spin;
  const double drive_mean = T_target > 0 ? sp.length / T_target : cfg.max_speed;
  if (sp.length / profile(hi, v) > drive_mean) {
    for (int it = 0; it < 40; ++it) {
      const double mid = 0.5 * (lo + hi);
      (sp.length / profile(mid, v) > drive_mean ? hi : lo) = mid;
    }
    profile(hi, v);
  }
  return sp;
}

// 4. The trajectory sampled at rate_hz: in-place turns, then the drive along the dense samples.
Trajectory sample_trajectory(const DriveCurve& curve, const SpeedProfile& speed, const Eigen::Vector3d& start,
                             const PlanningConfig& cfg) {
  const auto& dense = curve.dense;
  const auto& spins = curve.spins;
  const auto& sarc = speed.sarc;
  const auto& v = speed.v;
  const std::size_t N = dense.size();
  const double T_spin = speed.spin_time;
  Trajectory tr;
  // Drive time along the dense samples (td, turns excluded); each in-place turn starts when the
  // robot reaches its sample and shifts everything after it by its duration.
  std::vector<double> td(N, 0.0), spin_start(spins.size(), 0.0);
  for (std::size_t i = 1; i < N; ++i) td[i] = td[i - 1] + 2 * (sarc[i] - sarc[i - 1]) / std::max(1e-9, v[i] + v[i - 1]);
  double clock = td.back();
  {
    double shift = 0;
    for (std::size_t q = 0; q < spins.size(); ++q) {
      spin_start[q] = td[spins[q].at] + shift;
      shift += spins[q].duration;
    }
    clock += shift;
  }
  const double T = clock, dt = 1.0 / cfg.rate_hz;
  const int M = static_cast<int>(std::floor(T / dt)) + 2;
  tr.t.resize(M); tr.x.resize(M); tr.y.resize(M); tr.theta.resize(M); tr.v.resize(M); tr.omega.resize(M); tr.kappa.resize(M);
  tr.spin_duration = T_spin;
  std::size_t j = 1;
  for (int k = 0; k < M; ++k) {
    const double t = std::min(k * dt, T);
    tr.t[k] = t;
    bool spinning = false;
    for (std::size_t q = 0; q < spins.size(); ++q)
      if (t >= spin_start[q] && t < spin_start[q] + spins[q].duration) {
        // In-place turn: heading from the turn profile; curvature 0 (no path), omega = turn rate.
        const auto [ang, rate] = spin_state(cfg, spins[q], t - spin_start[q]);
        const auto& p = dense[spins[q].at];
        const double h0 = q == 0 && spins[q].at == 0 ? start.z() : wrap(p[2]);
        tr.x[k] = p[0];
        tr.y[k] = p[1];
        tr.theta[k] = wrap(h0 + ang);
        tr.v[k] = 0;
        tr.omega[k] = rate;
        tr.kappa[k] = 0;
        spinning = true;
        break;
      }
    if (spinning) continue;
    // The dense sample times skip the turn, so index the drive by the time minus turns before t.
    double tdrive = t;
    for (std::size_t q = 0; q < spins.size(); ++q)
      if (t >= spin_start[q] + spins[q].duration) tdrive -= spins[q].duration;
    while (j < N - 1 && td[j] < tdrive) ++j;
    const double t0 = td[j - 1], t1 = td[j];
    const double span = t1 - t0;
    const double a = span > 0 ? std::clamp((tdrive - t0) / span, 0.0, 1.0) : 1.0;
    const auto& p0 = dense[j - 1];
    const auto& p1 = dense[j];
    tr.x[k] = p0[0] + a * (p1[0] - p0[0]);
    tr.y[k] = p0[1] + a * (p1[1] - p0[1]);
    tr.theta[k] = wrap(p0[2] + a * wrap(p1[2] - p0[2]));
    tr.kappa[k] = p0[3] + a * (p1[3] - p0[3]);
    tr.v[k] = std::min(v[j - 1] + a * (v[j] - v[j - 1]), cfg.max_angular_speed / std::max(1e-9, std::abs(tr.kappa[k])));
    tr.omega[k] = tr.v[k] * tr.kappa[k];
  }
  return tr;
}

Trajectory plan_once(const OccupancyMap& map, const Eigen::Vector3d& start,
                     const std::vector<Eigen::Vector2d>& goals, const PlanningConfig& cfg) {
  if (goals.empty()) throw PlanningError("no goals given: pass at least one goal (x, y)");
  if (!(cfg.robot_radius >= 0) || !(cfg.max_speed > 0) || !(cfg.mean_speed > 0) ||
      !(cfg.max_angular_speed > 0) || !(cfg.rate_hz > 0) || !(cfg.max_accel > 0) ||
      !(cfg.subgoal_distance > 0) || !(cfg.min_subgoal_distance > 0))
    throw PlanningError("PlanningConfig: radius >= 0 and positive speeds, rate, acceleration, subgoal distances needed");
  if (!start.allFinite()) throw PlanningError("start pose is not finite");
  const GlobalPlanner& planner = [&]() -> const GlobalPlanner& {
    try {
      return global_planner(cfg.global_planner);
    } catch (const std::invalid_argument& e) {
      throw PlanningError(std::string("PlanningConfig: ") + e.what());
    }
  }();
  const OccupancyMap inflated = map.inflated(cfg.robot_radius);
  if (!map.is_free_point(start.x(), start.y()))
    throw PlanningError("start " + fmt(start.head<2>()) + " is inside an obstacle or off the map", PlanningError::Code::start_blocked);
  if (!inflated.is_free_point(start.x(), start.y()))
    throw PlanningError("start " + fmt(start.head<2>()) + " is within the robot radius (" + std::to_string(cfg.robot_radius) + " m) of an obstacle", PlanningError::Code::start_blocked);
  for (const auto& g : goals)
    if (!map.is_free_point(g.x(), g.y()))
      throw PlanningError("goal " + fmt(g) + " is inside an obstacle or off the map; move it into free space", PlanningError::Code::goal_blocked);


  const GlobalPath gp = plan_global_path(map, inflated, start, goals, cfg, planner);
  DriveCurve curve = follow_path(gp, start, inflated, cfg);
  SpeedProfile speed = velocity_profile(curve, cfg);
  Trajectory tr = sample_trajectory(curve, speed, start, cfg);
  // Below spin_threshold_deg the start heading is taken up by the first polynomial. On a short
  // hop that bends it hard, and the steering-rate limit (max_curvature_rate) then crawls: a
  // 0.33-m hop 35 deg off the heading took 40 s at 5 mm/s. A differential-drive robot can turn
  // in place first instead; keep whichever of the two is faster.
  if (curve.spins.empty() || curve.spins.front().at != 0) {
    try {
      DriveCurve spun = follow_path(gp, start, inflated, cfg, true);
      if (!spun.spins.empty() && spun.spins.front().at == 0) {
        SpeedProfile spun_speed = velocity_profile(spun, cfg);
        Trajectory alt = sample_trajectory(spun, spun_speed, start, cfg);
        if (alt.t.size() > 0 && tr.t.size() > 0 && alt.t[alt.t.size() - 1] < tr.t[tr.t.size() - 1]) {
          tr = std::move(alt);
          curve = std::move(spun);
          speed = std::move(spun_speed);
        }
      }
    } catch (const PlanningError&) {
      // no collision-free polynomial from the turned heading: keep the plan without the turn
    }
  }
  auto to_mat = [](const std::vector<Eigen::Vector2d>& v) {
    Eigen::MatrixX2d m(static_cast<Eigen::Index>(v.size()), 2);
    for (std::size_t i = 0; i < v.size(); ++i) m.row(static_cast<Eigen::Index>(i)) = v[i].transpose();
    return m;
  };
  tr.grid_path = to_mat(gp.grid);
  tr.path = to_mat(gp.path);
  tr.grid_path_length = gp.grid_length;
  tr.subgoals.resize(static_cast<Eigen::Index>(curve.subgoals.size()), 3);
  for (std::size_t i = 0; i < curve.subgoals.size(); ++i)
    tr.subgoals.row(static_cast<Eigen::Index>(i)) = curve.subgoals[i].transpose();
  tr.length = speed.length;
  return tr;
}
}  // namespace

}  // namespace soundmap
