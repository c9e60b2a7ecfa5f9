// Acceptance 1 of issue 5 (paper IV-A): pose tracking RMSE <= 3 cm / 1 deg over a >= 60 s drive,
// and global localization from a uniform prior converging within 5 m of travel.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "soundmap/constants.hpp"
#include "soundmap/localization.hpp"

using namespace soundmap;

namespace {

OccupancyMap room() { return OccupancyMap::load_ros(SOUNDMAP_DATA_DIR "/maps/paper_room.yaml"); }

// A 0.4 m/s loop around the room (the paper's mean speed), sampled at 10 Hz.
Eigen::MatrixX3d ellipse_drive(double seconds, double phase0 = 0.0) {
  const double a = 7.5, b = 3.5, v = 0.4, dt = 0.1;
  const int n = static_cast<int>(seconds / dt) + 1;
  Eigen::MatrixX3d p(n, 3);
  double phi = phase0;
  for (int k = 0; k < n; ++k) {
    const double dx = -a * std::sin(phi), dy = b * std::cos(phi);
    p.row(k) << a * std::cos(phi), b * std::sin(phi), std::atan2(dy, dx);
    phi += v * dt / std::hypot(dx, dy);
  }
  return p;
}

double wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }
}  // namespace

TEST(Localization, TrackingRmseWithinThreeCentimetres) {
  const auto map = room();
  const auto truth = ellipse_drive(70.0);
  LocalizationConfig cfg;
  const auto data = simulate_sensors(map, truth, cfg.laser, 0.03, 1.5, 7);
  ParticleFilterLocalizer loc(map, cfg);
  loc.init_pose(truth.row(0).transpose(), Eigen::Vector3d(0.1 * 0.1, 0.1 * 0.1, 0.05 * 0.05).asDiagonal());
  double se = 0, sh = 0, se_pf = 0, sh_pf = 0;
  int n = 0, min_particles = 1 << 30;
  for (Eigen::Index k = 1; k < truth.rows(); ++k) {
    const auto est = loc.step(data.odometry.row(k).transpose(), data.scans.row(k).transpose(), 0.1 * k);
    const Eigen::Vector3d t = truth.row(k).transpose();
    se += (est.mean.head<2>() - t.head<2>()).squaredNorm();
    sh += std::pow(wrap(est.mean.z() - t.z()), 2);
    se_pf += (est.pf_mean.head<2>() - t.head<2>()).squaredNorm();
    sh_pf += std::pow(wrap(est.pf_mean.z() - t.z()), 2);
    min_particles = std::min(min_particles, est.particles);
    ++n;
  }
  const double rmse = std::sqrt(se / n), hrmse = std::sqrt(sh / n) * 180 / kPi;
  std::printf("tracking %d steps (%.0f s): RMSE %.4f m, %.3f deg (PF mean alone %.4f m, %.3f deg), "
              "min particles %d\n", n, 0.1 * n, rmse, hrmse, std::sqrt(se_pf / n),
              std::sqrt(sh_pf / n) * 180 / kPi, min_particles);
  EXPECT_GE(0.1 * n, 60.0);
  EXPECT_LE(rmse, 0.03);
  EXPECT_LE(hrmse, 1.0);
  EXPECT_GE(min_particles, 1000);
}

TEST(Localization, GlobalLocalizationConvergesWithinFiveMetres) {
  const auto map = room();
  const auto truth = ellipse_drive(15.0, 2.0);
  LocalizationConfig cfg;
  const auto data = simulate_sensors(map, truth, cfg.laser, 0.03, 1.5, 11);
  ParticleFilterLocalizer loc(map, cfg);
  loc.init_global();
  double travelled = 0, converged_at = -1;
  int last_particles = 0;
  for (Eigen::Index k = 1; k < truth.rows(); ++k) {
    travelled += (truth.row(k) - truth.row(k - 1)).head<2>().norm();
    const auto est = loc.step(data.odometry.row(k).transpose(), data.scans.row(k).transpose());
    const double err = (est.mean.head<2>() - truth.row(k).head<2>().transpose()).norm();
    const double herr = std::abs(wrap(est.mean.z() - truth(k, 2)));
    if (err < 0.1 && herr < 0.05) {
      if (converged_at < 0) converged_at = travelled;
    } else {
      converged_at = -1;  // must stay converged to the end
    }
    last_particles = est.particles;
  }
  std::printf("global localization: converged after %.2f m of travel (drive %.1f m), final %d particles\n",
              converged_at, travelled, last_particles);
  ASSERT_GE(converged_at, 0.0);
  EXPECT_LE(converged_at, 5.0);
  EXPECT_LE(last_particles, cfg.max_particles);
}
