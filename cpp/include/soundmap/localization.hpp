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

namespace soundmap {

/// Laser range finder geometry and noise (paper V-A: a SICK scanner, 180 degrees).
struct LaserConfig {
  int rays = 181;
  double fov_deg = 180.0;     ///< rays spread evenly, right (-fov/2) to left (+fov/2)
  double max_range = 20.0;    ///< m; longer or missing returns are invalid
  double noise_std = 0.01;    ///< m, Gaussian range noise of the simulated scanner
  double outlier_rate = 0.01; ///< fraction of rays replaced by a random short return (clutter)
};

/// Tuning of the particle filter; defaults are the tuned values (see README / the report).
struct LocalizationConfig {
  int min_particles = 1000;       ///< KLD lower bound (acceptance: >= 1000 particles)
  int max_particles = 3000;       ///< KLD upper bound while tracking
  int global_particles = 40000;   ///< uniform prior size for global localization
  double kld_epsilon = 0.02;
  double kld_delta = 0.01;
  double kld_bin_xy = 0.1;        ///< m
  double kld_bin_phi_deg = 2.5;
  LaserConfig laser;
  double lf_sigma = 0.1;          ///< m, likelihood-field hit std (MRPT default 0.35)
  int lf_decimation = 5;          ///< use every n-th ray in the PF weights (MRPT default 5)
  double lf_max_corr_distance = 0.3;
  double lf_z_random = 0.05;
  bool lf_cache = true;           ///< MRPT's per-cell likelihood cache (fast, 1-cell granularity)
  double pow_factor = 1.0;        ///< weight = likelihood^pow (flattens over-confident scans)
  double global_pow_factor = 0.1; ///< tempered weights during global localization (keeps modes)
  double odom_std_xy = 0.03;      ///< m per step, must match the real odometry noise
  double odom_std_phi_deg = 1.5;  ///< deg per step
  bool refine = true;             ///< scan-to-map Gauss-Newton refinement of the output mean
  int refine_iterations = 8;
  bool refine_feedback = true;    ///< shift the particles by the refinement (keeps the PF on track)
  unsigned seed = 0;
  // Failure detection and recovery (augmented MCL). The likelihood is the mean per-ray scan
  // likelihood z_hit exp(-d^2 / 2 lf_sigma^2) + z_random at the particles, in (0, 1].
  bool recovery = true;           ///< inject particles when the filter is lost
  double alpha_slow = 0.01;       ///< long-term likelihood average, per step (10 Hz: ~10 s)
  double alpha_fast = 0.3;        ///< short-term likelihood average, per step (~0.3 s)
  double lost_ratio = 0.6;        ///< short / long below this: lost (inject)
  double lost_likelihood = 0.25;  ///< mean likelihood below this: lost, whatever the averages
  double agreement_tol = 0.15;    ///< m, a ray is explained when its end is this near the map
  double uncertain_std = 0.15;    ///< m, position std above this: uncertain
  double uncertain_std_deg = 5.0; ///< deg, heading std above this: uncertain
  double mode_separation = 1.0;   ///< m, particles further apart belong to different modes
  double mode_separation_deg = 45.0;
  double mode_min_share = 0.1;    ///< a mode with this share of the weight is a candidate pose
  double mode_equal_tol = 0.02;   ///< modes whose scan likelihood is this near the best are equal
  int recovery_particles = 6000;  ///< particles after an injection
  double recovery_keep = 0.1;     ///< share of the old particles kept on injection
  double recovery_uniform = 0.1;  ///< share of the injected particles uniform over free space
  double recovery_pow_factor = 0.3; ///< tempered weights until one mode is left
  int recovery_cooldown = 10;     ///< steps between injections
};

/// Localization health per step: `tracking` one compact mode that explains the scan; `uncertain`
/// converging or spread (just after a recovery, a weak scan); `lost` the particles do not explain
/// the scans (recovery under way); `ambiguous` several poses explain them equally (a symmetric
/// room) -- see PoseEstimate::modes. Poses taken while lost or ambiguous must not be trusted.
enum class LocalizationHealth { tracking = 0, uncertain = 1, lost = 2, ambiguous = 3 };
const char* to_string(LocalizationHealth h);

/// One localization output (paper IV-A): pose mean (x, y, theta) in the map frame and its 3 x 3
/// covariance; `pf_mean` is MRPT's particle mean before refinement.
struct PoseEstimate {
  double t = 0.0;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Identity();
  Eigen::Vector3d pf_mean = Eigen::Vector3d::Zero();
  int particles = 0;
  bool refined = false;
  LocalizationHealth health = LocalizationHealth::tracking;
  double likelihood = 0.0;  ///< mean per-ray scan likelihood at the particles this step
  double w_fast = 0.0;      ///< short-term average of `likelihood`
  double w_slow = 0.0;      ///< long-term average of `likelihood`
  double agreement = 0.0;   ///< share of the scan's returns explained by the map at `mean`
  bool injected = false;    ///< particles were injected (recovery) after this step
  /// Candidate poses, one row per mode with >= mode_min_share of the weight: x, y, theta, share;
  /// row 0 is the mode `mean` reports.
  Eigen::MatrixX4d modes;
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
