#include "soundmap/localization.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <mrpt/bayes/CParticleFilter.h>
#include <mrpt/maps/COccupancyGridMap2D.h>
#include <mrpt/obs/CActionCollection.h>
#include <mrpt/obs/CActionRobotMovement2D.h>
#include <mrpt/obs/CObservation2DRangeScan.h>
#include <mrpt/obs/CSensoryFrame.h>
#include <mrpt/poses/CPose2D.h>
#include <mrpt/random/RandomGenerators.h>
#include <mrpt/slam/CMonteCarloLocalization2D.h>
#include <random>
#include <stdexcept>

namespace soundmap {
namespace {

// The generator's normal distribution is protected; a pointer to member through a derived
// class reaches it without touching MRPT.
struct NormalCacheAccess : mrpt::random::CRandomGenerator {
  static void reset(mrpt::random::CRandomGenerator& g) {
    (g.*(&NormalCacheAccess::m_normdistribution)).reset();
  }
};
void reset_normal_cache(mrpt::random::CRandomGenerator& g) { NormalCacheAccess::reset(g); }

constexpr double kPi = 3.14159265358979323846;
double wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

// MRPT grids hold *free* probabilities: free 1, occupied 0, unknown 0.5. MRPT snaps grid limits to
// multiples of the resolution, so its grid lives in the "grid frame" = map frame shifted by the
// map origin (cell (0,0) at [0, r)^2); poses are shifted in and out by origin().
// `sub` > 1 supersamples every cell into sub x sub MRPT cells (see ParticleFilterLocalizer);
// `unknown_p` is the free probability given to unknown cells.
std::shared_ptr<mrpt::maps::COccupancyGridMap2D> to_mrpt(const OccupancyMap& m, int sub = 1,
                                                          float unknown_p = 0.5f) {
  auto g = std::make_shared<mrpt::maps::COccupancyGridMap2D>(
      0.0f, static_cast<float>(m.width() * m.resolution()), 0.0f,
      static_cast<float>(m.height() * m.resolution()), static_cast<float>(m.resolution() / sub));
  if (static_cast<int>(g->getSizeX()) != m.width() * sub || static_cast<int>(g->getSizeY()) != m.height() * sub)
    throw std::runtime_error("MRPT grid size differs from the map (non-integer extent?)");
  for (int iy = 0; iy < m.height() * sub; ++iy)
    for (int ix = 0; ix < m.width() * sub; ++ix) {
      const auto v = m.at(ix / sub, iy / sub);
      g->setCell(ix, iy, v == OccupancyMap::kFree ? 1.0f : (v == OccupancyMap::kOccupied ? 0.0f : unknown_p));
    }
  return g;
}

mrpt::obs::CObservation2DRangeScan::Ptr make_scan(const LaserConfig& laser) {
  auto scan = mrpt::obs::CObservation2DRangeScan::Create();
  scan->aperture = static_cast<float>(laser.fov_deg * kPi / 180.0);
  scan->rightToLeft = true;
  scan->maxRange = static_cast<float>(laser.max_range);
  scan->resizeScan(static_cast<std::size_t>(laser.rays));
  return scan;
}

// Signed Euclidean distance from sub-cell nodes to the nearest occupied-cell *face* (positive in
// free space, negative inside obstacles, truncated at +-d_max): the smooth target of the
// scan-to-map refinement. The sign matters: with an unsigned field a scan point that lands inside
// a wall has zero gradient and the wall stops constraining the pose.
class DistanceField {
 public:
  DistanceField(const OccupancyMap& m, int sub, double d_max)
      : x0_(m.origin_x()), y0_(m.origin_y()), step_(m.resolution() / sub), d_max_(d_max),
        nx_(m.width() * sub + 1), ny_(m.height() * sub + 1) {
    // Unknown counts as solid: beyond a wall a laser-built map is unknown, and treating it as free
    // would give a thin wall a false second zero-crossing on its far face (a local minimum one
    // wall thickness behind the truth).
    const auto occ = nearest(m, sub, [](std::int8_t v) { return v != OccupancyMap::kFree; });
    const auto fre = nearest(m, sub, [](std::int8_t v) { return v == OccupancyMap::kFree; });
    d_.resize(occ.size());
    for (std::size_t i = 0; i < occ.size(); ++i) d_[i] = occ[i] - fre[i];
  }
  // Bilinear value and gradient; outside the grid = d_max, flat.
  double eval(double x, double y, double& gx, double& gy) const {
    const double u = (x - x0_) / step_, v = (y - y0_) / step_;
    const int i = static_cast<int>(std::floor(u)), j = static_cast<int>(std::floor(v));
    if (i < 0 || j < 0 || i >= nx_ - 1 || j >= ny_ - 1) {
      gx = gy = 0;
      return d_max_;
    }
    const double a = u - i, b = v - j;
    const auto at = [&](int p, int q) { return static_cast<double>(d_[static_cast<std::size_t>(q) * nx_ + p]); };
    const double d00 = at(i, j), d10 = at(i + 1, j), d01 = at(i, j + 1), d11 = at(i + 1, j + 1);
    gx = ((d10 - d00) * (1 - b) + (d11 - d01) * b) / step_;
    gy = ((d01 - d00) * (1 - a) + (d11 - d10) * a) / step_;
    return d00 * (1 - a) * (1 - b) + d10 * a * (1 - b) + d01 * (1 - a) * b + d11 * a * b;
  }

 private:
  template <class Pred>
  std::vector<float> nearest(const OccupancyMap& m, int sub, Pred is_target) const {
    std::vector<float> d(static_cast<std::size_t>(nx_) * ny_, static_cast<float>(d_max_));
    const double r = m.resolution();
    const int w = static_cast<int>(std::ceil(d_max_ / step_)) + sub;
    for (int iy = 0; iy < m.height(); ++iy)
      for (int ix = 0; ix < m.width(); ++ix) {
        if (!is_target(m.at(ix, iy))) continue;
        const double cx0 = x0_ + ix * r, cx1 = cx0 + r, cy0 = y0_ + iy * r, cy1 = cy0 + r;
        const int kx = ix * sub, ky = iy * sub;
        for (int jy = std::max(0, ky - w); jy <= std::min(ny_ - 1, ky + sub + w); ++jy)
          for (int jx = std::max(0, kx - w); jx <= std::min(nx_ - 1, kx + sub + w); ++jx) {
            const double px = x0_ + jx * step_, py = y0_ + jy * step_;
            const double gx = std::max({cx0 - px, 0.0, px - cx1});
            const double gy = std::max({cy0 - py, 0.0, py - cy1});
            float& cell = d[static_cast<std::size_t>(jy) * nx_ + jx];
            cell = std::min(cell, static_cast<float>(std::sqrt(gx * gx + gy * gy)));
          }
      }
    return d;
  }

  double x0_, y0_, step_, d_max_;
  int nx_, ny_;
  std::vector<float> d_;
};

// MRPT's laserScanSimulator marches in whole-cell steps, so its ranges are off by up to ~0.1 m
// (it cannot simply march finer: it caps the step count). A real scanner is exact to its noise,
// so each return MRPT found is snapped to the exact face of the first non-free cell along the ray
// by an exact grid traversal (Amanatides-Woo) started 0.3 m before MRPT's hit.
double exact_hit(const OccupancyMap& m, double x, double y, double c, double s, double r_mrpt) {
  const double r0 = std::max(0.0, r_mrpt - 0.3), r1 = r_mrpt + 0.3, res = m.resolution();
  const double sx = x + r0 * c, sy = y + r0 * s;
  int ix = m.cell_x(sx), iy = m.cell_y(sy);
  if (!m.is_free(ix, iy)) return r_mrpt;
  const int stx = c > 0 ? 1 : -1, sty = s > 0 ? 1 : -1;
  const double inf = std::numeric_limits<double>::infinity();
  const double bx = m.origin_x() + (ix + (stx > 0 ? 1 : 0)) * res, by = m.origin_y() + (iy + (sty > 0 ? 1 : 0)) * res;
  double tx = std::abs(c) > 1e-12 ? (bx - sx) / c : inf, ty = std::abs(s) > 1e-12 ? (by - sy) / s : inf;
  const double dtx = std::abs(c) > 1e-12 ? res / std::abs(c) : inf, dty = std::abs(s) > 1e-12 ? res / std::abs(s) : inf;
  while (true) {
    double t;
    if (tx < ty) { t = tx; tx += dtx; ix += stx; } else { t = ty; ty += dty; iy += sty; }
    if (r0 + t > r1) return r_mrpt;
    if (!m.is_free(ix, iy)) return r0 + t;
  }
}

}  // namespace

Eigen::Vector3d pose_difference(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  const double c = std::cos(a.z()), s = std::sin(a.z());
  const double dx = b.x() - a.x(), dy = b.y() - a.y();
  return {c * dx + s * dy, -s * dx + c * dy, wrap(b.z() - a.z())};
}

struct ParticleFilterLocalizer::Impl {
  std::shared_ptr<mrpt::maps::COccupancyGridMap2D> grid;
  mrpt::slam::CMonteCarloLocalization2D pdf;
  mrpt::bayes::CParticleFilter pf;
  mrpt::obs::CActionRobotMovement2D::TMotionModelOptions motion;
  DistanceField field;
  Eigen::VectorXd cos_a, sin_a;
  Eigen::Vector3d origin;  // map frame = grid frame + origin
  bool global_phase = false;  // true from init_global until the cloud has collapsed to one pose
  explicit Impl(const OccupancyMap& m)
      : grid(to_mrpt(m, 4, 0.0f)), field(m, 4, 0.4), origin(m.origin_x(), m.origin_y(), 0.0) {}
};

ParticleFilterLocalizer::ParticleFilterLocalizer(const OccupancyMap& map, LocalizationConfig config)
    : config_(std::move(config)) {
  const auto& c = config_;
  if (c.min_particles < 1 || c.max_particles < c.min_particles)
    throw std::invalid_argument("LocalizationConfig: need 1 <= min_particles <= max_particles");
  if (c.laser.rays < 2 || !(c.laser.max_range > 0) || !(c.laser.fov_deg > 0))
    throw std::invalid_argument("LocalizationConfig: laser needs >= 2 rays, fov > 0, max_range > 0");
  if (!(c.lf_sigma > 0) || c.lf_decimation < 1)
    throw std::invalid_argument("LocalizationConfig: lf_sigma > 0 and lf_decimation >= 1 needed");
  impl_ = std::make_unique<Impl>(map);
  // MRPT samples from one process-wide generator: seeding it here makes a run reproducible.
  // randomize() reseeds the Mersenne twister but not its normal distribution, which may hold
  // the second value of an earlier Box-Muller pair: reset that too, or a second filter in the
  // same process draws differently from the first (seen: 2.5e-7 m between identical runs).
  mrpt::random::getRandomGenerator().randomize(c.seed);
  reset_normal_cache(mrpt::random::getRandomGenerator());

  auto& lo = impl_->grid->likelihoodOptions;
  lo.likelihoodMethod = mrpt::maps::COccupancyGridMap2D::lmLikelihoodField_Thrun;
  lo.LF_stdHit = static_cast<float>(c.lf_sigma);
  lo.LF_decimation = static_cast<uint32_t>(c.lf_decimation);
  lo.LF_maxCorrsDistance = static_cast<float>(c.lf_max_corr_distance);
  lo.LF_maxRange = static_cast<float>(c.laser.max_range);
  lo.LF_zRandom = static_cast<float>(c.lf_z_random);
  lo.LF_zHit = static_cast<float>(1.0 - c.lf_z_random);
  lo.enableLikelihoodCache = c.lf_cache;

  auto& pdf = impl_->pdf;
  pdf.options.metricMap = impl_->grid;
  pdf.options.KLD_params.KLD_minSampleSize = static_cast<unsigned>(c.min_particles);
  pdf.options.KLD_params.KLD_maxSampleSize = static_cast<unsigned>(c.max_particles);
  pdf.options.KLD_params.KLD_epsilon = c.kld_epsilon;
  pdf.options.KLD_params.KLD_delta = c.kld_delta;
  pdf.options.KLD_params.KLD_binSize_XY = c.kld_bin_xy;
  pdf.options.KLD_params.KLD_binSize_PHI = c.kld_bin_phi_deg * kPi / 180.0;

  auto& po = impl_->pf.m_options;
  po.PF_algorithm = mrpt::bayes::CParticleFilter::pfStandardProposal;
  po.adaptiveSampleSize = true;
  po.resamplingMethod = mrpt::bayes::CParticleFilter::prMultinomial;  // KLD requires it
  po.powFactor = c.pow_factor;
  po.sampleSize = static_cast<unsigned>(c.min_particles);

  // Odometry motion model: the odometry's own per-step noise, no distance-proportional terms.
  auto& gm = impl_->motion.gaussianModel;
  impl_->motion.modelSelection = mrpt::obs::CActionRobotMovement2D::mmGaussian;
  gm.a1 = gm.a2 = gm.a3 = gm.a4 = 0.0;
  gm.minStdXY = c.odom_std_xy;
  gm.minStdPHI = c.odom_std_phi_deg * kPi / 180.0;

  const int n = c.laser.rays;
  impl_->cos_a.resize(n);
  impl_->sin_a.resize(n);
  const double fov = c.laser.fov_deg * kPi / 180.0;
  for (int i = 0; i < n; ++i) {
    const double a = -0.5 * fov + fov * i / (n - 1);
    impl_->cos_a[i] = std::cos(a);
    impl_->sin_a[i] = std::sin(a);
  }
  init_global();
}

ParticleFilterLocalizer::~ParticleFilterLocalizer() = default;
ParticleFilterLocalizer::ParticleFilterLocalizer(ParticleFilterLocalizer&&) noexcept = default;
ParticleFilterLocalizer& ParticleFilterLocalizer::operator=(ParticleFilterLocalizer&&) noexcept = default;

void ParticleFilterLocalizer::init_pose(const Eigen::Vector3d& mean, const Eigen::Matrix3d& cov) {
  Eigen::LLT<Eigen::Matrix3d> llt(cov);
  if (llt.info() != Eigen::Success) throw std::invalid_argument("init_pose: cov must be positive definite");
  const Eigen::Matrix3d L = llt.matrixL();
  auto& pdf = impl_->pdf;
  const int n = config_.min_particles;
  pdf.resetDeterministic(mrpt::math::TPose2D(0, 0, 0), static_cast<std::size_t>(n));
  auto& rng = mrpt::random::getRandomGenerator();
  for (auto& p : pdf.m_particles) {
    const Eigen::Vector3d z(rng.drawGaussian1D_normalized(), rng.drawGaussian1D_normalized(),
                            rng.drawGaussian1D_normalized());
    const Eigen::Vector3d s = mean - impl_->origin + L * z;
    p.d = mrpt::math::TPose2D(s.x(), s.y(), wrap(s.z()));
    p.log_w = 0;
  }
  pdf.options.KLD_params.KLD_maxSampleSize = static_cast<unsigned>(config_.max_particles);
  impl_->global_phase = false;
  impl_->pf.m_options.powFactor = config_.pow_factor;
}

void ParticleFilterLocalizer::init_global() {
  auto& pdf = impl_->pdf;
  // Uniform over free cells (MRPT: free probability >= 0.7), any heading. The KLD bound shrinks the
  // set back to min_particles once the posterior has collapsed onto one pose.
  pdf.options.KLD_params.KLD_maxSampleSize =
      static_cast<unsigned>(std::max(config_.global_particles, config_.max_particles));
  pdf.resetUniformFreeSpace(impl_->grid.get(), 0.7, std::max(config_.global_particles, config_.min_particles));
  // While several poses explain the scans (a near-symmetric room), tempered weights
  // (likelihood^global_pow_factor) keep every mode alive for a few steps instead of collapsing
  // onto the first lucky particle; no refinement until one mode is left.
  impl_->global_phase = true;
  impl_->pf.m_options.powFactor = config_.global_pow_factor;
}

PoseEstimate ParticleFilterLocalizer::step(const Eigen::Vector3d& odom, const Eigen::VectorXd& ranges,
                                           double t) {
  const auto& c = config_;
  if (ranges.size() != c.laser.rays)
    throw std::invalid_argument("step: scan has " + std::to_string(ranges.size()) + " ranges, the laser config " +
                                std::to_string(c.laser.rays));
  if (!odom.allFinite()) throw std::invalid_argument("step: odometry increment is not finite");
  mrpt::obs::CActionRobotMovement2D act;
  act.computeFromOdometry(mrpt::poses::CPose2D(odom.x(), odom.y(), odom.z()), impl_->motion);
  mrpt::obs::CActionCollection actions;
  actions.insert(act);

  auto scan = make_scan(c.laser);
  for (int i = 0; i < c.laser.rays; ++i) {
    const double r = ranges[i];
    const bool ok = std::isfinite(r) && r > 0 && r < c.laser.max_range;
    scan->setScanRange(static_cast<std::size_t>(i), ok ? static_cast<float>(r) : scan->maxRange);
    scan->setScanRangeValidity(static_cast<std::size_t>(i), ok);
  }
  mrpt::obs::CSensoryFrame sf;
  sf.insert(scan);

  // After a large uniform prior, let KLD shrink to the tracking bound once the cloud is compact.
  auto& pdf = impl_->pdf;
  impl_->pf.executeOn(pdf, &actions, &sf);
  const auto [cov33, mean2] = pdf.getCovarianceAndMean();
  if (pdf.size() <= static_cast<std::size_t>(c.max_particles))
    pdf.options.KLD_params.KLD_maxSampleSize = static_cast<unsigned>(c.max_particles);

  PoseEstimate est;
  est.t = t;
  est.pf_mean = Eigen::Vector3d(mean2.x(), mean2.y(), mean2.phi()) + impl_->origin;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) est.cov(i, j) = cov33(i, j);
  est.particles = static_cast<int>(pdf.size());
  est.mean = est.pf_mean;

  // Scan-to-map refinement of the mean: Gauss-Newton on the sub-cell distance field with a
  // Huber weight and a 0.25 m gate (clutter returns are dropped). Only trusted when the PF has
  // converged (position std < 0.3 m) and the step stays inside the PF's 3-sigma ellipse.
  const double pos_std = std::sqrt(std::max(0.0, 0.5 * (est.cov(0, 0) + est.cov(1, 1))));
  if (impl_->global_phase && pos_std < 0.1 && std::sqrt(std::max(0.0, est.cov(2, 2))) < 0.05) {
    impl_->global_phase = false;  // one mode left: track
    impl_->pf.m_options.powFactor = c.pow_factor;
  }
  if (c.refine && !impl_->global_phase && pos_std < 0.3) {
    Eigen::Vector3d x = est.pf_mean;
    int used = 0;
    for (int it = 0; it < c.refine_iterations; ++it) {
      Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
      Eigen::Vector3d g = Eigen::Vector3d::Zero();
      const double cs = std::cos(x.z()), sn = std::sin(x.z());
      used = 0;
      for (int i = 0; i < c.laser.rays; ++i) {
        const double r = ranges[i];
        if (!(std::isfinite(r) && r > 0 && r < c.laser.max_range)) continue;
        const double px = r * impl_->cos_a[i], py = r * impl_->sin_a[i];
        const double qx = x.x() + cs * px - sn * py, qy = x.y() + sn * px + cs * py;
        double gx, gy;
        const double d = impl_->field.eval(qx, qy, gx, gy);
        if (std::abs(d) > 0.25) continue;
        const double w = std::abs(d) < 0.03 ? 1.0 : 0.03 / std::abs(d);
        const Eigen::Vector3d J(gx, gy, gx * (-sn * px - cs * py) + gy * (cs * px - sn * py));
        H += w * J * J.transpose();
        g += w * J * d;
        ++used;
      }
      if (used < 10) break;
      H.diagonal().array() += 1e-6;
      const Eigen::Vector3d dx = -H.ldlt().solve(g);
      x += dx;
      x.z() = wrap(x.z());
      if (dx.head<2>().norm() < 1e-5 && std::abs(dx.z()) < 1e-6) break;
    }
    Eigen::Vector3d diff = x - est.pf_mean;
    diff.z() = wrap(diff.z());
    const double gate_xy = 3.0 * pos_std + 0.05, gate_th = 3.0 * std::sqrt(std::max(0.0, est.cov(2, 2))) + 0.05;
    if (used >= 10 && x.allFinite() && diff.head<2>().norm() < gate_xy && std::abs(diff.z()) < gate_th) {
      est.mean = x;
      est.refined = true;
      if (c.refine_feedback) {
        // Re-centre the particle cloud on the matched pose (a scan-matching-corrected proposal,
        // as in GMapping): the cloud keeps its spread, loses the likelihood-field bias.
        for (auto& p : pdf.m_particles) {
          p.d.x += diff.x();
          p.d.y += diff.y();
          p.d.phi = wrap(p.d.phi + diff.z());
        }
      }
    }
  }
  return est;
}

Eigen::MatrixX3d ParticleFilterLocalizer::particles() const {
  const auto& ps = impl_->pdf.m_particles;
  Eigen::MatrixX3d out(static_cast<Eigen::Index>(ps.size()), 3);
  for (std::size_t i = 0; i < ps.size(); ++i) out.row(static_cast<Eigen::Index>(i)) << ps[i].d.x + impl_->origin.x(),
                                                    ps[i].d.y + impl_->origin.y(), ps[i].d.phi;
  return out;
}

SensorData simulate_sensors(const OccupancyMap& map, const Eigen::MatrixX3d& poses, const LaserConfig& laser,
                            double odom_std_xy, double odom_std_phi_deg, unsigned seed) {
  if (poses.rows() < 1) throw std::invalid_argument("simulate_sensors: no poses");
  if (!poses.allFinite()) throw std::invalid_argument("simulate_sensors: poses contain NaN/Inf");
  const auto grid = to_mrpt(map);
  std::mt19937 gen(seed);
  std::normal_distribution<double> n01(0.0, 1.0);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  SensorData out;
  out.odometry.setZero(poses.rows(), 3);
  out.scans.resize(poses.rows(), laser.rays);
  const double sphi = odom_std_phi_deg * kPi / 180.0;
  const double fov = laser.fov_deg * kPi / 180.0;
  auto scan = make_scan(laser);
  for (Eigen::Index k = 0; k < poses.rows(); ++k) {
    const Eigen::Vector3d p = poses.row(k).transpose();
    if (k > 0) {
      const Eigen::Vector3d inc = pose_difference(poses.row(k - 1).transpose(), p);
      out.odometry.row(k) << inc.x() + odom_std_xy * n01(gen), inc.y() + odom_std_xy * n01(gen),
          wrap(inc.z() + sphi * n01(gen));
    }
    grid->laserScanSimulator(*scan, mrpt::poses::CPose2D(p.x() - map.origin_x(), p.y() - map.origin_y(), p.z()),
                             0.6f, static_cast<std::size_t>(laser.rays), 0.0f);
    for (int i = 0; i < laser.rays; ++i) {
      double r = scan->getScanRange(static_cast<std::size_t>(i));
      if (scan->getScanRangeValidity(static_cast<std::size_t>(i))) {
        const double a = p.z() - 0.5 * fov + fov * i / (laser.rays - 1);
        r = exact_hit(map, p.x(), p.y(), std::cos(a), std::sin(a), r);
      }
      if (!scan->getScanRangeValidity(static_cast<std::size_t>(i)) || r >= laser.max_range) {
        out.scans(k, i) = std::numeric_limits<double>::quiet_NaN();
        continue;
      }
      if (u01(gen) < laser.outlier_rate) r = 0.1 + (r - 0.1) * u01(gen);  // clutter in front
      else r += laser.noise_std * n01(gen);
      out.scans(k, i) = r;
    }
  }
  return out;
}

}  // namespace soundmap
