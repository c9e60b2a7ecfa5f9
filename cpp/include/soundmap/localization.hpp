// Particle-filter robot localization on a known grid map (paper IV-A, V-A), on MRPT 2.5:
// mrpt::slam::CMonteCarloLocalization2D with the likelihood-field laser model, the odometry motion
// model (CActionRobotMovement2D, Gaussian) and KLD-adaptive sample size. The paper's robot ran this
// at ~6 Hz on a 190 x 115 px map.
// Accuracy notes (why the defaults are what they are):
//  - MRPT's likelihood field measures a scan point's distance to the nearest occupied cell
//    *centre*; a laser hits the cell *face*, half a cell (5 cm) nearer. On the 0.1 m map that biases
//    the pose by up to 5 cm, so the PF runs on a 4x supersampled copy of the map (2.5 cm cells).
//  - The PF mean is refined by a continuous scan-to-map match (Gauss-Newton on a signed sub-cell
//    distance field), which removes the residual particle-sampling error.
// Failure detection and recovery (augmented MCL, Thrun et al. "Probabilistic Robotics" 8.3.5, as
// AMCL's recovery_alpha_slow/fast): a short- and a long-term average of the scan likelihood at the
// particles; when the short one falls well below the long one the cloud no longer explains the
// scans (an odometry glitch, a kidnapping) and particles are injected from the current scan
// (sensor resetting: poses where this scan fits the map) and uniformly over free space, into the
// same MRPT filter. Distinct modes the scans cannot tell apart are reported, not averaged.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "soundmap/occupancy_map.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// The (simulated) laser scanner; config keys localization.laser_<field>.
#define SOUNDMAP_LASER_PARAMS(X)                                                                 \
  X(int, rays, 181, "", "", 2.0, kInf, "SICK-like scanner, 180 deg (paper V-A)")               \
  X(double, fov_deg, 180.0, "", "deg", 0.0, 360.0,                                             \
    "rays spread evenly, right (-fov/2) to left (+fov/2)")                                     \
  X(double, max_range, 20.0, "", "m", 0.0, kInf, "longer or missing returns are invalid")      \
  X(double, noise_std, 0.01, "", "m", 0.0, kInf, "Gaussian range noise of the simulated scanner") \
  X(double, outlier_rate, 0.01, "", "", 0.0, 1.0,                                              \
    "fraction of rays replaced by a random short return (simulated clutter)")

struct LaserConfig {
  SOUNDMAP_PARAMS(LaserConfig, SOUNDMAP_LASER_PARAMS)
};

/// MRPT particle filter (paper IV-A, V-A); defaults are the tuned values (soundmap.robot).
/// Failure detection and recovery (augmented MCL, as AMCL's recovery_alpha_slow/fast): the
/// likelihood is the mean per-ray scan likelihood z_hit exp(-d^2 / 2 lf_sigma^2) + z_random at
/// the particles, in (0, 1], with its short- and long-term averages.
#define SOUNDMAP_LOCALIZATION_PARAMS(X)                                                          \
  X(int, min_particles, 1000, "", "", 1.0, kInf, "KLD lower bound")                            \
  X(int, max_particles, 3000, "", "", 1.0, kInf, "KLD upper bound while tracking")             \
  X(int, global_particles, 40000, "", "", 1.0, kInf, "uniform prior for global localization")  \
  X(double, kld_epsilon, 0.02, "", "", 0.0, kInf, "KLD sampling error bound")                  \
  X(double, kld_delta, 0.01, "", "", 0.0, 1.0, "KLD sampling confidence")                      \
  X(double, kld_bin_xy, 0.1, "", "m", 0.0, kInf, "KLD histogram bin")                          \
  X(double, kld_bin_phi_deg, 2.5, "", "deg", 0.0, kInf, "KLD histogram bin")                   \
  X(LaserConfig, laser, {}, "laser_", "", -kInf, kInf, "the laser scanner")                   \
  X(double, lf_sigma, 0.1, "", "m", 0.0, kInf, "likelihood-field hit std (MRPT default 0.35)") \
  X(int, lf_decimation, 5, "", "", 1.0, kInf, "every n-th ray weighs the particles")           \
  X(double, lf_max_corr_distance, 0.3, "", "m", 0.0, kInf, "likelihood-field reach")           \
  X(double, lf_z_random, 0.05, "", "", 0.0, 1.0, "likelihood-field random-return share")       \
  X(bool, lf_cache, true, "", "", -kInf, kInf,                                                 \
    "MRPT's per-cell likelihood cache (fast, 1-cell granularity)")                             \
  X(double, pow_factor, 1.0, "", "", 0.0, kInf,                                                \
    "weight = likelihood^pow (flattens over-confident scans)")                                 \
  X(double, global_pow_factor, 0.1, "", "", 0.0, kInf,                                         \
    "tempered weights while globally localizing (keeps modes)")                                \
  X(double, odom_std_xy, 0.03, "", "m", 0.0, kInf,                                             \
    "per step: the odometry's noise (motion model = sensor model)")                            \
  X(double, odom_std_phi_deg, 1.5, "", "deg", 0.0, kInf, "per step")                           \
  X(bool, refine, true, "", "", -kInf, kInf, "scan-to-map Gauss-Newton refinement of the PF mean") \
  X(int, refine_iterations, 8, "", "", 0.0, kInf, "Gauss-Newton iterations per step")          \
  X(bool, refine_feedback, true, "", "", -kInf, kInf, "re-centre the particles on the refined pose") \
  X(unsigned, seed, 0, "", "", 0.0, 4294967295.0, "the filter's random seed")                  \
  X(bool, recovery, true, "", "", -kInf, kInf,                                                 \
    "inject particles (sensor resetting + uniform) when lost")                                 \
  X(double, alpha_slow, 0.01, "", "", 0.0, 1.0, "long-term likelihood average per step (~10 s at 10 Hz)") \
  X(double, alpha_fast, 0.3, "", "", 0.0, 1.0, "short-term likelihood average per step (~0.3 s)") \
  X(double, lost_ratio, 0.6, "", "", 0.0, kInf, "short / long average below this: lost")       \
  X(double, lost_likelihood, 0.25, "", "", 0.0, kInf, "mean per-ray likelihood below this: lost") \
  X(double, agreement_tol, 0.15, "", "m", 0.0, kInf, "a return is explained by the map within this distance") \
  X(double, uncertain_std, 0.15, "", "m", 0.0, kInf, "position std above this: uncertain")     \
  X(double, uncertain_std_deg, 5.0, "", "deg", 0.0, kInf, "heading std above this: uncertain") \
  X(double, mode_separation, 1.0, "", "m", 0.0, kInf,                                          \
    "particles further apart belong to different modes")                                       \
  X(double, mode_separation_deg, 45.0, "", "deg", 0.0, kInf, "... or further apart in heading") \
  X(double, mode_min_share, 0.1, "", "", 0.0, 1.0,                                             \
    "a mode with this share of the weight is a candidate pose")                                \
  X(double, mode_equal_tol, 0.02, "", "", 0.0, kInf,                                           \
    "modes whose scan likelihood is this near the best are equal")                             \
  X(int, recovery_particles, 6000, "", "", 1.0, kInf, "particles after an injection")          \
  X(double, recovery_keep, 0.1, "", "", 0.0, 1.0, "share of the old particles kept on injection") \
  X(double, recovery_uniform, 0.1, "", "", 0.0, 1.0,                                           \
    "share of the injected particles uniform over free space")                                 \
  X(double, recovery_pow_factor, 0.3, "", "", 0.0, kInf,                                       \
    "tempered weights after an injection, until one mode is left")                             \
  X(int, recovery_cooldown, 10, "", "", 0.0, kInf, "steps between injections")

struct LocalizationConfig {
  SOUNDMAP_PARAMS(LocalizationConfig, SOUNDMAP_LOCALIZATION_PARAMS)
};

/// Localization health per step: `tracking` one compact mode that explains the scan; `uncertain`
/// converging or spread (just after a recovery, a weak scan); `lost` the particles do not explain
/// the scans (recovery under way); `ambiguous` several poses explain them equally (a symmetric
/// room) -- see PoseEstimate::modes. Poses taken while lost or ambiguous must not be trusted.
enum class LocalizationHealth { tracking = 0, uncertain = 1, lost = 2, ambiguous = 3 };
const char* to_string(LocalizationHealth h);

/// One localization output (paper IV-A): pose mean (x, y, theta) in the map frame and its 3 x 3
/// covariance; `pf_mean` is MRPT's particle mean before refinement.
#define SOUNDMAP_POSE_ESTIMATE_FIELDS(X)                                                          \
  X(double, t, 0.0, "s")                                                                          \
  X(Eigen::Vector3d, mean, Eigen::Vector3d::Zero(), "x, y, theta (m, m, rad), map frame")         \
  X(Eigen::Matrix3d, cov, Eigen::Matrix3d::Identity(), "3 x 3 covariance of mean")                \
  X(Eigen::Vector3d, pf_mean, Eigen::Vector3d::Zero(), "MRPT's particle mean before refinement")  \
  X(int, particles, 0, "particles this step")                                                     \
  X(bool, refined, false, "the mean was refined by scan matching")                                \
  X(LocalizationHealth, health, LocalizationHealth::tracking, "health state (bound as a string)") \
  X(double, likelihood, 0.0, "mean per-ray scan likelihood at the particles this step")           \
  X(double, w_fast, 0.0, "short-term average of `likelihood`")                                    \
  X(double, w_slow, 0.0, "long-term average of `likelihood`")                                     \
  X(double, agreement, 0.0, "share of the scan's returns explained by the map at `mean`")         \
  X(bool, injected, false, "particles were injected (recovery) after this step")                  \
  X(Eigen::MatrixX4d, modes, {},                                                                  \
    "candidate poses, one row per mode with >= mode_min_share of "                                \
    "the weight: x, y, theta, share; row 0 is the mode `mean` "                                   \
    "reports")

struct PoseEstimate {
  SOUNDMAP_FIELDS(PoseEstimate, SOUNDMAP_POSE_ESTIMATE_FIELDS)
};

class ParticleFilterLocalizer {
 public:
  ParticleFilterLocalizer(const OccupancyMap& map, LocalizationConfig config = {});
  ~ParticleFilterLocalizer();
  ParticleFilterLocalizer(ParticleFilterLocalizer&&) noexcept;
  ParticleFilterLocalizer& operator=(ParticleFilterLocalizer&&) noexcept;

  /// Pose tracking: particles drawn from N(mean, cov).
  void init_pose(const Eigen::Vector3d& mean, const Eigen::Matrix3d& cov);
  /// Global localization: particles uniform over the map's free space, any heading.
  void init_global();
  /// One PF step: odometry increment (dx, dy, dtheta) in the robot frame since the last step, and
  /// the laser ranges (rays,) from right to left (NaN/inf/<= 0/>= max_range = no return).
  PoseEstimate step(const Eigen::Vector3d& odometry_increment, const Eigen::VectorXd& ranges,
                    double t = 0.0);
  /// The particles (x, y, theta) as an N x 3 matrix (for plots and tests).
  Eigen::MatrixX3d particles() const;
  const LocalizationConfig& config() const { return config_; }

 private:
  struct Impl;
  void inject(const std::vector<Eigen::Vector2d>& returns, const std::vector<Eigen::Vector2d>& decimated);
  void balance_modes(const std::vector<Eigen::Vector3d>& modes);
  LocalizationConfig config_;
  std::unique_ptr<Impl> impl_;
};

/// Simulated robot sensors along a true trajectory (paper V-A: wheel odometry + SICK laser).
struct SensorData {
  Eigen::MatrixX3d odometry;  ///< row i: noisy increment from pose i-1 to i (row 0 = zeros)
  Eigen::MatrixXd scans;      ///< row i: ranges at pose i (NaN = no return)
};

/// Odometry = true increment + N(0, odom_std) per step; scans from MRPT's laserScanSimulator on
/// the map at the true pose plus Gaussian range noise and clutter outliers. Deterministic per seed.
SensorData simulate_sensors(const OccupancyMap& map, const Eigen::MatrixX3d& true_poses,
                            const LaserConfig& laser, double odom_std_xy, double odom_std_phi_deg,
                            unsigned seed);

/// Relative pose b (-) a in a's frame (the odometry increment from a to b).
Eigen::Vector3d pose_difference(const Eigen::Vector3d& a, const Eigen::Vector3d& b);

}  // namespace soundmap
