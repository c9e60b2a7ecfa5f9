// Motion triangulation with RANSAC (paper IV-C-2, Table I), plus the reliability of each position
// (a 2x2 covariance), which the paper names as future work (VII).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>

namespace soundmap {

struct TriangulationParams {
  double window = 2.0;                  ///< s of bearings used (paper VI-A)
  int max_bearings = 24;                ///< N: newest-to-oldest even subsample of the window
  double min_bearing_spread_deg = 5.0;  ///< below: 'nearly parallel' -> direction only (Table I-2)
  double min_pair_angle_deg = 3.0;      ///< pairs of rays closer in angle are dropped
  double min_baseline = 0.3;            ///< m between the two robot positions of a pair
  double max_range = 15.0;              ///< m; cross points / positions further away are dropped
  int min_cross_points = 6;             ///< fewer -> no position
  int ransac_starts = 4;  ///< random starts of the LTS search (+ the median, + a warm start)
  double trim = 0.5;                    ///< first i = trim * K points of least mean squared error
  double inlier_cutoff = 2.5;           ///< grow i with points within cutoff x robust radius
  bool refine = true;  ///< bearing-only least squares from the RANSAC inliers (else paper mean)
  double bearing_noise_floor_deg = 0.5;   ///< lower bound of the residual-estimated noise
  double bearing_inlier_sigmas = 4.0;     ///< bearings with |residual| > this x sigma are outliers
  double max_position_std = 1.5;  ///< m; a larger 1-sigma major axis -> direction ('unreliable')
  double max_relative_std = 0.35;  ///< ... or one larger than this fraction of the range
  std::uint64_t seed = 0;
};

enum class EstimateKind { None, Direction, Position };

/// One stream's estimate at one time step (Table I). `reason` says why there is no position:
/// "" (position), "too_few_bearings", "bearings_parallel", "too_few_cross_points",
/// "unreliable_position", "out_of_range".
struct SourceEstimate {
  EstimateKind kind = EstimateKind::None;
  std::string reason;
  Eigen::Vector2d position = Eigen::Vector2d::Zero();      ///< map frame, m (kind Position)
  Eigen::Matrix2d covariance = Eigen::Matrix2d::Zero();    ///< m^2 (kind Position)
  Eigen::Vector2d cross_point_mean = Eigen::Vector2d::Zero();  ///< paper's Table I-7 estimate
  double bearing = 0.0;          ///< circular mean global bearing of the window (rad)
  double bearing_spread = 0.0;   ///< rad, change of bearing across the window (noise-robust)
  double bearing_noise = 0.0;    ///< rad, estimated from the inlier residuals
  int bearings_used = 0;         ///< N
  int inlier_bearings = 0;
  int cross_points = 0;          ///< K <= N(N-1)/2 after the pair filters
  int inlier_cross_points = 0;   ///< the i of Table I-6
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
