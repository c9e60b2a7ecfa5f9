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

#include "soundmap/constants.hpp"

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
  // Recovery state (augmented MCL): likelihood averages, steps since the last injection.
  double w_slow = -1.0, w_fast = -1.0;
  int since_injection = 1 << 20;
  std::vector<Eigen::Vector2d> free_cells;  // map-frame lower-left corners of the free cells
  std::vector<Eigen::Vector2d> coarse;      // candidate positions of sensor resetting
  double cell = 0.1;
  std::mt19937 rng;
  explicit Impl(const OccupancyMap& m)
      : grid(to_mrpt(m, 4, 0.0f)), field(m, 4, 0.4), origin(m.origin_x(), m.origin_y(), 0.0),
        cell(m.resolution()) {
    const int stride = std::max(1, static_cast<int>(std::lround(0.2 / m.resolution())));
    for (int iy = 0; iy < m.height(); ++iy)
      for (int ix = 0; ix < m.width(); ++ix) {
        if (m.at(ix, iy) != OccupancyMap::kFree) continue;
        const Eigen::Vector2d c(m.origin_x() + ix * m.resolution(), m.origin_y() + iy * m.resolution());
        free_cells.push_back(c);
        if (ix % stride == 0 && iy % stride == 0) coarse.emplace_back(c.array() + 0.5 * m.resolution());
      }
  }

  // Mean of f(d) over the scan points `pts` (robot frame) seen from map-frame pose x, d the
  // signed distance of each point's end to the map; 0 without points.
  template <class F>
  double mean_over_returns(const Eigen::Vector3d& x, const std::vector<Eigen::Vector2d>& pts, F f) const {
    if (pts.empty()) return 0.0;
    const double cs = std::cos(x.z()), sn = std::sin(x.z());
    double sum = 0, gx, gy;
    for (const auto& p : pts) sum += f(field.eval(x.x() + cs * p.x() - sn * p.y(), x.y() + sn * p.x() + cs * p.y(), gx, gy));
    return sum / static_cast<double>(pts.size());
  }

  // Mean per-ray likelihood at pose x: the likelihood-field model z_hit exp(-d^2 / 2 sigma^2) +
  // z_random on the sub-cell distance field.
  double score(const Eigen::Vector3d& x, const std::vector<Eigen::Vector2d>& pts, double sigma,
               double z_rand) const {
    const double k = -0.5 / (sigma * sigma);
    return mean_over_returns(x, pts, [&](double d) { return (1.0 - z_rand) * std::exp(k * d * d) + z_rand; });
  }

  // Share of the returns whose end lies within tol of the map at pose x.
  double agreement(const Eigen::Vector3d& x, const std::vector<Eigen::Vector2d>& pts, double tol) const {
    return mean_over_returns(x, pts, [&](double d) { return std::abs(d) < tol ? 1.0 : 0.0; });
  }

  // Scan-to-map Gauss-Newton from x (map frame) on the signed distance field, Huber weight and a
  // 0.25 m gate (clutter returns are dropped). Returns the rays used in the last iteration.
  int match(Eigen::Vector3d& x, const std::vector<Eigen::Vector2d>& pts, int iterations) const {
    int used = 0;
    for (int it = 0; it < iterations; ++it) {
      Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
      Eigen::Vector3d g = Eigen::Vector3d::Zero();
      const double cs = std::cos(x.z()), sn = std::sin(x.z());
      used = 0;
      for (const auto& p : pts) {
        const double px = p.x(), py = p.y();
        double gx, gy;
        const double d = field.eval(x.x() + cs * px - sn * py, x.y() + sn * px + cs * py, gx, gy);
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
    return used;
  }

  Eigen::Vector3d uniform_free_pose() {
    std::uniform_int_distribution<std::size_t> pick(0, free_cells.size() - 1);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const auto& c = free_cells[pick(rng)];
    return {c.x() + cell * u(rng), c.y() + cell * u(rng), wrap(kTwoPi * u(rng))};
  }
};

namespace {

// Do two poses (map frame) belong to one mode of the cloud?
bool same_mode(const Eigen::Vector3d& p, const Eigen::Vector3d& q, double sep, double sep_phi) {
  return (p.head<2>() - q.head<2>()).norm() < sep && std::abs(wrap(p.z() - q.z())) < sep_phi;
}

// One mode of the particle cloud: weighted mean pose, covariance and share of the weight.
struct Mode {
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  double share = 0.0;
};

// Greedy clustering of (a stride subsample of) the particles in order of weight: a particle joins
// the first mode whose seed lies within `sep` m and `sep_phi` rad, else seeds a new one (at most
// 16; the rest counts as spread). Means are taken on the unit circle for the heading.
std::vector<Mode> find_modes(const mrpt::slam::CMonteCarloLocalization2D& pdf, const Eigen::Vector3d& origin,
                             double sep, double sep_phi) {
  const auto& ps = pdf.m_particles;
  const std::size_t n = ps.size(), stride = std::max<std::size_t>(1, n / 1500);
  std::vector<std::size_t> idx;
  for (std::size_t i = 0; i < n; i += stride) idx.push_back(i);
  double max_lw = -std::numeric_limits<double>::infinity();
  for (auto i : idx) max_lw = std::max(max_lw, ps[i].log_w);
  std::vector<double> w(idx.size());
  double total = 0;
  for (std::size_t k = 0; k < idx.size(); ++k) total += (w[k] = std::exp(ps[idx[k]].log_w - max_lw));
  std::vector<std::size_t> order(idx.size());
  for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return w[a] > w[b]; });
  struct Acc { Eigen::Vector3d seed; double w = 0, sx = 0, sy = 0, sc = 0, ss = 0, sxx = 0, syy = 0, sxy = 0; };
  std::vector<Acc> acc;
  std::vector<std::vector<std::size_t>> members;
  for (auto k : order) {
    const auto& d = ps[idx[k]].d;
    const Eigen::Vector3d p(d.x + origin.x(), d.y + origin.y(), d.phi);
    std::size_t j = 0;
    while (j < acc.size() && !same_mode(p, acc[j].seed, sep, sep_phi)) ++j;
    if (j == acc.size()) {
      if (acc.size() == 16) continue;
      acc.push_back({p});
      members.emplace_back();
    }
    auto& a = acc[j];
    a.w += w[k];
    a.sx += w[k] * p.x();
    a.sy += w[k] * p.y();
    a.sc += w[k] * std::cos(p.z());
    a.ss += w[k] * std::sin(p.z());
    a.sxx += w[k] * p.x() * p.x();
    a.syy += w[k] * p.y() * p.y();
    a.sxy += w[k] * p.x() * p.y();
    members[j].push_back(k);
  }
  std::vector<Mode> modes;
  for (std::size_t j = 0; j < acc.size(); ++j) {
    const auto& a = acc[j];
    Mode m;
    m.share = a.w / total;
    m.mean << a.sx / a.w, a.sy / a.w, std::atan2(a.ss, a.sc);
    m.cov(0, 0) = std::max(0.0, a.sxx / a.w - m.mean.x() * m.mean.x());
    m.cov(1, 1) = std::max(0.0, a.syy / a.w - m.mean.y() * m.mean.y());
    m.cov(0, 1) = m.cov(1, 0) = a.sxy / a.w - m.mean.x() * m.mean.y();
    double sphi = 0;
    for (auto k : members[j]) sphi += w[k] * std::pow(wrap(ps[idx[k]].d.phi - m.mean.z()), 2);
    m.cov(2, 2) = sphi / a.w;
    modes.push_back(m);
  }
  std::stable_sort(modes.begin(), modes.end(), [](const Mode& a, const Mode& b) { return a.share > b.share; });
  return modes;
}

}  // namespace

const char* to_string(LocalizationHealth h) {
  switch (h) {
    case LocalizationHealth::tracking: return "tracking";
    case LocalizationHealth::uncertain: return "uncertain";
    case LocalizationHealth::lost: return "lost";
    case LocalizationHealth::ambiguous: return "ambiguous";
  }
  return "?";
}

ParticleFilterLocalizer::ParticleFilterLocalizer(const OccupancyMap& map, LocalizationConfig config)
    : config_(std::move(config)) {
  const auto& c = config_;
  if (c.min_particles < 1 || c.max_particles < c.min_particles)
    throw std::invalid_argument("LocalizationConfig: need 1 <= min_particles <= max_particles");
  if (c.laser.rays < 2 || !(c.laser.max_range > 0) || !(c.laser.fov_deg > 0))
    throw std::invalid_argument("LocalizationConfig: laser needs >= 2 rays, fov > 0, max_range > 0");
  if (!(c.lf_sigma > 0) || c.lf_decimation < 1)
    throw std::invalid_argument("LocalizationConfig: lf_sigma > 0 and lf_decimation >= 1 needed");
  if (!(c.alpha_slow > 0 && c.alpha_slow < c.alpha_fast && c.alpha_fast <= 1) || !(c.lost_ratio > 0) ||
      c.recovery_particles < c.min_particles || !(c.recovery_keep >= 0 && c.recovery_keep < 1) ||
      !(c.recovery_uniform >= 0 && c.recovery_uniform <= 1) || !(c.mode_min_share > 0 && c.mode_min_share <= 0.5) ||
      !(c.mode_separation > 0) || !(c.recovery_pow_factor > 0))
    throw std::invalid_argument(
        "LocalizationConfig: recovery needs 0 < alpha_slow < alpha_fast <= 1, lost_ratio > 0, "
        "recovery_particles >= min_particles, 0 <= recovery_keep < 1, 0 <= recovery_uniform <= 1, "
        "0 < mode_min_share <= 0.5, mode_separation > 0, recovery_pow_factor > 0");
  impl_ = std::make_unique<Impl>(map);
  if (impl_->free_cells.empty()) throw std::invalid_argument("map has no free cell to localize in");
  impl_->rng.seed(c.seed);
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
  impl_->w_slow = impl_->w_fast = -1.0;
  impl_->since_injection = 1 << 20;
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
  impl_->w_slow = impl_->w_fast = -1.0;
  impl_->since_injection = 1 << 20;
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
  auto& im = *impl_;
  auto& pdf = im.pdf;
  im.pf.executeOn(pdf, &actions, &sf);
  const auto [cov33, mean2] = pdf.getCovarianceAndMean();
  if (pdf.size() <= static_cast<std::size_t>(c.max_particles))
    pdf.options.KLD_params.KLD_maxSampleSize = static_cast<unsigned>(c.max_particles);

  PoseEstimate est;
  est.t = t;
  est.pf_mean = Eigen::Vector3d(mean2.x(), mean2.y(), mean2.phi()) + im.origin;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) est.cov(i, j) = cov33(i, j);
  est.particles = static_cast<int>(pdf.size());
  est.mean = est.pf_mean;

  // The scan's returns in the robot frame: all of them (matching, agreement) and every
  // lf_decimation-th (the likelihood, as the filter weighs them).
  std::vector<Eigen::Vector2d> pts, dec;
  for (int i = 0; i < c.laser.rays; ++i) {
    const double r = ranges[i];
    if (!(std::isfinite(r) && r > 0 && r < c.laser.max_range)) continue;
    pts.emplace_back(r * im.cos_a[i], r * im.sin_a[i]);
    if (i % c.lf_decimation == 0) dec.push_back(pts.back());
  }

  // Modes of the cloud: with several, the mean of all particles lies between them and means
  // nothing; the strongest mode is reported, the others are candidates.
  const auto modes = find_modes(pdf, im.origin, c.mode_separation, c.mode_separation_deg * kPi / 180.0);
  std::vector<const Mode*> strong;
  double covered = 0;
  for (const auto& m : modes)
    if (m.share >= c.mode_min_share) {
      strong.push_back(&m);
      covered += m.share;
    }
  if (strong.size() > 1 || (strong.size() == 1 && strong[0]->share < 0.9)) {
    est.mean = strong[0]->mean;
    est.cov = strong[0]->cov;
  }

  // Scan-to-map refinement of the mean (Gauss-Newton on the sub-cell distance field). Only
  // trusted when the PF has converged (position std < 0.3 m) and the step stays inside the PF's
  // 3-sigma ellipse.
  const double pos_std = std::sqrt(std::max(0.0, 0.5 * (est.cov(0, 0) + est.cov(1, 1))));
  const double phi_std = std::sqrt(std::max(0.0, est.cov(2, 2)));
  if (im.global_phase && strong.size() == 1 && strong[0]->share > 0.97 && pos_std < 0.1 && phi_std < 0.05) {
    im.global_phase = false;  // one mode left: track
    im.pf.m_options.powFactor = c.pow_factor;
  }
  if (c.refine && !im.global_phase && pos_std < 0.3) {
    Eigen::Vector3d x = est.mean;
    const int used = im.match(x, pts, c.refine_iterations);
    Eigen::Vector3d diff = x - est.mean;
    diff.z() = wrap(diff.z());
    const double gate_xy = 3.0 * pos_std + 0.05, gate_th = 3.0 * phi_std + 0.05;
    bool accept = used >= 10 && x.allFinite() && diff.head<2>().norm() < gate_xy && std::abs(diff.z()) < gate_th;
    // A displaced piece of furniture (or a person standing still) pulls the particle mean between
    // the map's fit and its own, out of the gate above. Scan matching from a few starts around the
    // mean finds the pose that explains clearly more of the scan; that one is taken instead.
    const Eigen::Vector3d base = accept ? x : est.mean;
    const double ag0 = im.agreement(base, pts, c.agreement_tol);
    if (ag0 < 0.9) {
      Eigen::Vector3d best = base;
      double best_ag = ag0;
      for (int k = 0; k < 8; ++k) {
        const double a = kPi * k / 4;
        Eigen::Vector3d y = base + Eigen::Vector3d(0.2 * std::cos(a), 0.2 * std::sin(a), 0.0);
        if (im.match(y, pts, c.refine_iterations) < 10 || !y.allFinite()) continue;
        const double ag = im.agreement(y, pts, c.agreement_tol);
        if (ag > best_ag) best_ag = ag, best = y;
      }
      Eigen::Vector3d d2 = best - est.mean;
      d2.z() = wrap(d2.z());
      if (best_ag > ag0 + 0.1 && d2.head<2>().norm() < 0.6 && std::abs(d2.z()) < 0.2) {
        x = best;
        diff = d2;
        accept = true;
      }
    }
    if (accept) {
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

  // Failure detection (augmented MCL): the scan likelihood at (a stride sample of) the particles,
  // against its short- and long-term averages; and the share of returns the map explains at the
  // reported pose.
  {
    const auto& ps = pdf.m_particles;
    const std::size_t stride = std::max<std::size_t>(1, ps.size() / 200);
    double sum = 0;
    int n = 0;
    for (std::size_t i = 0; i < ps.size(); i += stride, ++n)
      sum += im.score(Eigen::Vector3d(ps[i].d.x, ps[i].d.y, ps[i].d.phi) + im.origin, dec, c.lf_sigma, c.lf_z_random);
    est.likelihood = n ? sum / n : 0.0;
  }
  if (im.w_slow < 0) im.w_slow = im.w_fast = est.likelihood;
  im.w_slow += c.alpha_slow * (est.likelihood - im.w_slow);
  im.w_fast += c.alpha_fast * (est.likelihood - im.w_fast);
  est.w_slow = im.w_slow;
  est.w_fast = im.w_fast;
  est.agreement = im.agreement(est.mean, pts, c.agreement_tol);
  ++im.since_injection;

  const bool few_returns = dec.size() < 5;
  const bool lost = !few_returns && (im.w_fast < c.lost_ratio * im.w_slow || est.likelihood < c.lost_likelihood ||
                                     covered < 0.5);
  // Several modes are a real ambiguity only when each explains the scan as well as the best:
  // each mode's pose is matched to the scan and scored on all returns. Equal modes are kept at
  // equal particle counts: resampling would otherwise let one die by chance (a symmetric room's
  // twins), and the filter would silently pick one. Once the scans tell them apart (a mode falls
  // below the best by more than mode_equal_tol) the tempered weights decide.
  int explaining = 0;
  std::vector<Eigen::Vector3d> matched;
  if (strong.size() > 1) {
    std::vector<double> sc;
    for (const auto* m : strong) {
      Eigen::Vector3d x = m->mean;
      if (im.match(x, pts, c.refine_iterations) < 10 || !x.allFinite()) x = m->mean;
      matched.push_back(x);
      sc.push_back(im.score(x, pts, c.lf_sigma, c.lf_z_random));
    }
    const double best = *std::max_element(sc.begin(), sc.end());
    std::vector<Eigen::Vector3d> equal;
    for (std::size_t k = 0; k < strong.size(); ++k)
      if (sc[k] >= best - c.mode_equal_tol) equal.push_back(strong[k]->mean);
    explaining = static_cast<int>(equal.size());
    if (explaining > 1) balance_modes(equal);
  }
  if (lost)
    est.health = LocalizationHealth::lost;
  else if (explaining > 1)
    est.health = LocalizationHealth::ambiguous;
  else if (im.global_phase || few_returns || pos_std > c.uncertain_std || phi_std > c.uncertain_std_deg * kPi / 180.0)
    est.health = LocalizationHealth::uncertain;
  else
    est.health = LocalizationHealth::tracking;
  est.modes.resize(static_cast<Eigen::Index>(strong.size()), 4);
  for (std::size_t k = 0; k < strong.size(); ++k)
    est.modes.row(static_cast<Eigen::Index>(k)) << (matched.empty() ? strong[k]->mean : matched[k]).transpose(),
        strong[k]->share;

  // Recovery: the particles no longer explain the scans. Inject poses where this scan fits
  // (sensor resetting: the best coarse candidates, refined by scan matching) and uniform ones,
  // keep a few old particles (a false alarm costs little), and let the tempered filter pick.
  if (c.recovery && lost && im.since_injection >= c.recovery_cooldown) {
    inject(pts, dec);
    est.injected = true;
  }
  return est;
}

void ParticleFilterLocalizer::balance_modes(const std::vector<Eigen::Vector3d>& modes) {
  const auto& c = config_;
  auto& im = *impl_;
  auto& ps = im.pdf.m_particles;
  const double sep_phi = c.mode_separation_deg * kPi / 180.0;
  std::vector<std::vector<std::size_t>> members(modes.size());
  for (std::size_t i = 0; i < ps.size(); ++i) {
    const Eigen::Vector3d p = Eigen::Vector3d(ps[i].d.x, ps[i].d.y, ps[i].d.phi) + im.origin;
    for (std::size_t j = 0; j < modes.size(); ++j)
      if (same_mode(p, modes[j], c.mode_separation, sep_phi)) {
        members[j].push_back(i);
        break;
      }
  }
  std::size_t total = 0;
  for (const auto& m : members) total += m.size();
  const std::size_t target = total / modes.size();
  // Particles of the modes above the target are overwritten by copies from those below it.
  std::vector<std::size_t> spare;
  for (auto& m : members)
    if (m.size() > target) {
      std::shuffle(m.begin(), m.end(), im.rng);
      spare.insert(spare.end(), m.begin() + static_cast<std::ptrdiff_t>(target), m.end());
    }
  std::size_t next = 0;
  for (const auto& m : members) {
    if (m.empty()) continue;
    std::uniform_int_distribution<std::size_t> pick(0, m.size() - 1);
    for (std::size_t k = m.size(); k < target && next < spare.size(); ++k) ps[spare[next++]] = ps[m[pick(im.rng)]];
  }
}

void ParticleFilterLocalizer::inject(const std::vector<Eigen::Vector2d>& pts, const std::vector<Eigen::Vector2d>& dec) {
  const auto& c = config_;
  auto& im = *impl_;
  auto& pdf = im.pdf;
  std::normal_distribution<double> n01(0.0, 1.0);
  // Coarse candidates: every 0.2 m of free space x 24 headings, scored on the decimated returns.
  constexpr int kHeadings = 24;
  std::vector<std::pair<double, Eigen::Vector3d>> cand;
  cand.reserve(im.coarse.size() * kHeadings);
  for (const auto& p : im.coarse)
    for (int h = 0; h < kHeadings; ++h) {
      const Eigen::Vector3d x(p.x(), p.y(), wrap(kTwoPi * h / kHeadings));
      cand.emplace_back(im.score(x, dec, c.lf_sigma, c.lf_z_random), x);
    }
  const std::size_t top = std::min<std::size_t>(cand.size(), 64);
  std::partial_sort(cand.begin(), cand.begin() + static_cast<std::ptrdiff_t>(top), cand.end(),
                    [](const auto& a, const auto& b) { return a.first > b.first; });
  // Refine the best by scan matching and keep the distinct ones that fit about as well as the best.
  std::vector<std::pair<double, Eigen::Vector3d>> fits;
  for (std::size_t k = 0; k < top; ++k) {
    Eigen::Vector3d x = cand[k].second;
    im.match(x, pts, 12);
    if (!x.allFinite()) continue;
    const double s = im.score(x, dec, c.lf_sigma, c.lf_z_random);
    bool dup = false;
    for (auto& f : fits)
      if ((f.second.head<2>() - x.head<2>()).norm() < 0.3 && std::abs(wrap(f.second.z() - x.z())) < 0.25) {
        if (s > f.first) f = {s, x};
        dup = true;
        break;
      }
    if (!dup) fits.emplace_back(s, x);
  }
  std::stable_sort(fits.begin(), fits.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
  const double best = fits.empty() ? 0.0 : fits.front().first;
  std::vector<Eigen::Vector3d> seeds;
  for (const auto& f : fits)
    if (f.first >= 0.8 * best && seeds.size() < 8) seeds.push_back(f.second);

  const std::size_t n_total = static_cast<std::size_t>(c.recovery_particles);
  const std::size_t n_keep = std::min(pdf.m_particles.size(), static_cast<std::size_t>(c.recovery_keep * n_total));
  std::vector<mrpt::math::TPose2D> out;
  out.reserve(n_total);
  const auto& old = pdf.m_particles;
  for (std::size_t k = 0; k < n_keep; ++k) out.push_back(old[k * old.size() / std::max<std::size_t>(n_keep, 1)].d);
  const std::size_t n_new = n_total - n_keep;
  const std::size_t n_uniform = seeds.empty() ? n_new : static_cast<std::size_t>(c.recovery_uniform * n_new);
  for (std::size_t k = 0; k < n_uniform; ++k) {
    const Eigen::Vector3d x = im.uniform_free_pose() - im.origin;
    out.emplace_back(x.x(), x.y(), x.z());
  }
  const double sxy = std::max(0.05, c.odom_std_xy), sphi = std::max(0.03, c.odom_std_phi_deg * kPi / 180.0);
  for (std::size_t k = 0; out.size() < n_total; ++k) {
    const Eigen::Vector3d x = seeds[k % seeds.size()] - im.origin;
    out.emplace_back(x.x() + sxy * n01(im.rng), x.y() + sxy * n01(im.rng), wrap(x.z() + sphi * n01(im.rng)));
  }
  pdf.resetDeterministic(mrpt::math::TPose2D(0, 0, 0), out.size());
  for (std::size_t k = 0; k < out.size(); ++k) {
    pdf.m_particles[k].d = out[k];
    pdf.m_particles[k].log_w = 0;
  }
  pdf.options.KLD_params.KLD_maxSampleSize =
      static_cast<unsigned>(std::max({c.global_particles, c.max_particles, c.recovery_particles}));
  im.global_phase = true;
  im.pf.m_options.powFactor = c.recovery_pow_factor;
  im.since_injection = 0;
  im.w_fast = im.w_slow;  // the averages restart from the long-term level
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
