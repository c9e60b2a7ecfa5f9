// Motion triangulation with RANSAC (paper IV-C-2, Table I), plus the reliability of each position
// (a 2x2 covariance), which the paper names as future work (VII).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>

#include "soundmap/params.hpp"

namespace soundmap {

/// RANSAC motion triangulation, Table I of the paper (IV-C-2), and position reliability.
#define SOUNDMAP_TRIANGULATION_PARAMS(X)                                                         \
  X(double, window, 2.0, "", "s", 0.0, kInf, "bearings used (paper VI-A)")                     \
  X(int, max_bearings, 24, "", "", 2.0, kInf,                                                  \
    "N: even subsample of the window for the N(N-1)/2 cross points")                           \
  X(double, min_bearing_spread_deg, 5.0, "", "deg", 0.0, kInf,                                 \
    "below this the bearings are 'nearly parallel': direction only (Table I-2)")               \
  X(double, min_pair_angle_deg, 3.0, "", "deg", 0.0, kInf,                                     \
    "cross points of pairs of rays closer in angle than this are dropped")                     \
  X(double, min_baseline, 0.3, "", "m", 0.0, kInf,                                             \
    "between the two robot positions of a pair (paper: 330 mm)")                               \
  X(double, max_range, 15.0, "", "m", 0.0, kInf,                                               \
    "cross points / positions further away are dropped")                                       \
  X(int, min_cross_points, 6, "", "", 0.0, kInf, "fewer valid cross points -> no position")    \
  X(int, ransac_starts, 4, "", "", 1.0, kInf,                                                  \
    "random starts of the least-squares search (+ the median, + a warm start)")                \
  X(double, trim, 0.5, "", "", 0.0, 1.0,                                                       \
    "the search's first i = trim * K points of least mean squared error")                      \
  X(double, inlier_cutoff, 2.5, "", "", 0.0, kInf,                                             \
    "grow i with the points within this x the robust radius")                                  \
  X(bool, refine, true, "", "", -kInf, kInf,                                                   \
    "bearing-only least squares from the RANSAC inliers (false: the paper's mean)")            \
  X(double, bearing_noise_floor_deg, 0.5, "", "deg", 0.0, kInf,                                \
    "lower bound of the bearing noise estimated from the residuals")                           \
  X(double, bearing_inlier_sigmas, 4.0, "", "", 0.0, kInf,                                     \
    "bearings further than this x sigma from the estimate are outliers")                       \
  X(double, max_position_std, 1.5, "", "m", 0.0, kInf,                                         \
    "1-sigma major axis above this -> direction only ('unreliable')")                          \
  X(double, max_relative_std, 0.35, "", "", 0.0, kInf, "... or above this fraction of the range") \
  X(std::uint64_t, seed, 0, "", "", 0.0, kInf,                                                 \
    "seed of the random search (xor the stream id)")

struct TriangulationParams {
  SOUNDMAP_PARAMS(TriangulationParams, SOUNDMAP_TRIANGULATION_PARAMS)
};

enum class EstimateKind { None, Direction, Position };

/// One stream's estimate at one time step (Table I). `reason` says why there is no position:
/// "" (position), "too_few_bearings", "bearings_parallel", "too_few_cross_points",
/// "unreliable_position", "out_of_range".
#define SOUNDMAP_SOURCE_ESTIMATE_FIELDS(X)                                                     \
  X(EstimateKind, kind, EstimateKind::None, "position, direction or none (bound as a string)") \
  X(std::string, reason, {}, "why there is no position (\"\" for a position)")                 \
  X(Eigen::Vector2d, position, Eigen::Vector2d::Zero(), "map frame, m (kind Position)")        \
  X(Eigen::Matrix2d, covariance, Eigen::Matrix2d::Zero(), "m^2 (kind Position)")               \
  X(Eigen::Vector2d, cross_point_mean, Eigen::Vector2d::Zero(), "paper's Table I-7 estimate")  \
  X(double, bearing, 0.0, "circular mean global bearing of the window (rad)")                  \
  X(double, bearing_spread, 0.0, "rad, change of bearing across the window (noise-robust)")    \
  X(double, bearing_noise, 0.0, "rad, estimated from the inlier residuals")                    \
  X(int, bearings_used, 0, "N")                                                                \
  X(int, inlier_bearings, 0, "bearings consistent with the estimate")                          \
  X(int, cross_points, 0, "K <= N(N-1)/2 after the pair filters")                              \
  X(int, inlier_cross_points, 0, "the i of Table I-6")

struct SourceEstimate {
  SOUNDMAP_FIELDS(SourceEstimate, SOUNDMAP_SOURCE_ESTIMATE_FIELDS)
};

/// Table I for one stream: bearings phi_k (global, rad) measured from robot positions (x_k, y_k).
/// Deterministic: the random search uses `params.seed ^ salt` (salt, e.g., the stream id).
class RansacTriangulator {
 public:
  explicit RansacTriangulator(const TriangulationParams& params = {});
  const TriangulationParams& params() const { return params_; }

  /// Inputs in time order (oldest first); only the caller's window is passed. `warm_start`
  /// (e.g., the stream's previous estimate) is one more start of the search.
  SourceEstimate estimate(const Eigen::Ref<const Eigen::VectorXd>& x,
                          const Eigen::Ref<const Eigen::VectorXd>& y,
                          const Eigen::Ref<const Eigen::VectorXd>& bearing,
                          std::uint64_t salt = 0,
                          std::optional<Eigen::Vector2d> warm_start = std::nullopt) const;

  /// All valid pair cross points (2 x K): drops near-parallel pairs, short baselines, points
  /// behind either ray and beyond max_range (Table I-4).
  Eigen::Matrix2Xd cross_points(const Eigen::Ref<const Eigen::VectorXd>& x,
                                const Eigen::Ref<const Eigen::VectorXd>& y,
                                const Eigen::Ref<const Eigen::VectorXd>& bearing) const;

 private:
  // Inlier bearings, least-squares refinement, covariance and reliability gate.
  SourceEstimate& finish(SourceEstimate& est, const Eigen::Ref<const Eigen::VectorXd>& x,
                         const Eigen::Ref<const Eigen::VectorXd>& y,
                         const Eigen::Ref<const Eigen::VectorXd>& bearing,
                         const Eigen::Vector2d& mean) const;
  TriangulationParams params_;
};

/// Wrap an angle to (-pi, pi].
double wrap_angle(double a);

}  // namespace soundmap
