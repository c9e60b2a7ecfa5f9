#include "soundmap/triangulation.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <optional>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "soundmap/constants.hpp"

namespace soundmap {

namespace {

double circular_mean(const Eigen::Ref<const Eigen::VectorXd>& a) {
  return std::atan2(a.array().sin().sum(), a.array().cos().sum());
}

// Robust direction of a set of bearings: ref + median of the wrapped offsets from ref, so a few
// gross outliers (reflections, wrong detections) cannot drag it.
double median_direction(const Eigen::Ref<const Eigen::VectorXd>& a, double ref) {
  std::vector<double> d(static_cast<size_t>(a.size()));
  for (Eigen::Index k = 0; k < a.size(); ++k) {
    d[static_cast<size_t>(k)] = wrap_angle(a[k] - ref);
  }
  const size_t mid = d.size() / 2;
  std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(mid), d.end());
  return wrap_angle(ref + d[mid]);
}

// Bearing-only least squares (Gauss-Newton on the angular residuals) over the rays in `use`.
// Returns false if the normal matrix is singular or the iterate leaves the valid region.
bool refine_position(const Eigen::Ref<const Eigen::VectorXd>& x,
                     const Eigen::Ref<const Eigen::VectorXd>& y,
                     const Eigen::Ref<const Eigen::VectorXd>& phi, const std::vector<char>& use,
                     double max_range, Eigen::Vector2d& s) {
  for (int iter = 0; iter < 8; ++iter) {
    Eigen::Matrix2d h = Eigen::Matrix2d::Zero();
    Eigen::Vector2d g = Eigen::Vector2d::Zero();
    for (Eigen::Index k = 0; k < phi.size(); ++k) {
      if (!use[static_cast<size_t>(k)]) continue;
      const double dx = s.x() - x[k], dy = s.y() - y[k];
      const double r2 = dx * dx + dy * dy;
      if (r2 < 1e-6) return false;
      const Eigen::Vector2d jac(-dy / r2, dx / r2);  // d atan2(dy, dx) / d s
      const double res = wrap_angle(phi[k] - std::atan2(dy, dx));
      h.noalias() += jac * jac.transpose();
      g.noalias() += jac * res;
    }
    if (h.determinant() <= 1e-12 * h.squaredNorm()) return false;
    const Eigen::Vector2d step = h.ldlt().solve(g);
    s += step;
    if (!s.allFinite() || step.norm() > 2.0 * max_range) return false;
    if (step.norm() < 1e-4) break;  // 0.1 mm
  }
  return true;
}

}  // namespace

double wrap_angle(double a) {
  a = std::fmod(a + kPi, kTwoPi);
  if (a <= 0.0) a += kTwoPi;
  return a - kPi;
}

RansacTriangulator::RansacTriangulator(const TriangulationParams& params) : params_(params) {
  if (params_.max_bearings < 2) throw std::invalid_argument("max_bearings must be >= 2");
  // Stated limits (python/soundmap/limits.py): N(N-1)/2 cross points per estimate, one
  // least-squares search per start.
  if (params_.max_bearings > 1000)
    throw std::invalid_argument("triangulation.max_bearings must be at most 1000 (the limit), got " +
                                std::to_string(params_.max_bearings));
  if (params_.ransac_starts > 1000)
    throw std::invalid_argument("triangulation.ransac_starts must be at most 1000 (the limit), got " +
                                std::to_string(params_.ransac_starts));
  if (!(params_.trim > 0.0 && params_.trim <= 1.0)) {
    throw std::invalid_argument("trim must be in (0, 1]");
  }
  if (params_.ransac_starts < 1) throw std::invalid_argument("ransac_starts must be >= 1");
  // Values that silently disable Table I (no window, no range, no position ever).
  if (!(params_.window > 0.0)) {
    throw std::invalid_argument("triangulation.window must be > 0 s (got " +
                                std::to_string(params_.window) + ")");
  }
  if (!(params_.max_range > 0.0) || !(params_.max_position_std > 0.0) ||
      !(params_.max_relative_std > 0.0) || params_.min_cross_points < 1) {
    throw std::invalid_argument(
        "triangulation.max_range, max_position_std and max_relative_std must be > 0 and "
        "min_cross_points >= 1");
  }
}

Eigen::Matrix2Xd RansacTriangulator::cross_points(
    const Eigen::Ref<const Eigen::VectorXd>& x, const Eigen::Ref<const Eigen::VectorXd>& y,
    const Eigen::Ref<const Eigen::VectorXd>& bearing) const {
  const Eigen::Index n = bearing.size();
  const Eigen::ArrayXd ux = bearing.array().cos(), uy = bearing.array().sin();
  const double min_sin = std::sin(params_.min_pair_angle_deg * kDeg);
  const double min_b2 = params_.min_baseline * params_.min_baseline;
  Eigen::Matrix2Xd out(2, n * (n - 1) / 2);
  Eigen::Index k = 0;
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index j = i + 1; j < n; ++j) {
      // p_i + r_i u_i = p_j + r_j u_j, solved by 2-D cross products.
      const double det = ux[i] * uy[j] - uy[i] * ux[j];
      if (std::abs(det) < min_sin) continue;  // nearly parallel rays
      const double dx = x[j] - x[i], dy = y[j] - y[i];
      if (dx * dx + dy * dy < min_b2) continue;  // robot positions too close
      const double ri = (dx * uy[j] - dy * ux[j]) / det;
      const double rj = (dx * uy[i] - dy * ux[i]) / det;
      if (ri <= 0.0 || rj <= 0.0) continue;  // behind either ray
      if (ri > params_.max_range || rj > params_.max_range) continue;
      out(0, k) = x[i] + ri * ux[i];
      out(1, k) = y[i] + ri * uy[i];
      ++k;
    }
  }
  out.conservativeResize(2, k);
  return out;
}

SourceEstimate RansacTriangulator::estimate(const Eigen::Ref<const Eigen::VectorXd>& x_all,
                                            const Eigen::Ref<const Eigen::VectorXd>& y_all,
                                            const Eigen::Ref<const Eigen::VectorXd>& bearing_all,
                                            std::uint64_t salt,
                                            std::optional<Eigen::Vector2d> warm_start) const {
  const Eigen::Index n_all = bearing_all.size();
  if (x_all.size() != n_all || y_all.size() != n_all) {
    throw std::invalid_argument("x, y and bearing must have the same length");
  }
  // The last N bearings of the window: an even subsample keeping the oldest and the newest, so
  // the baseline stays the whole window while the pair count stays <= N(N-1)/2.
  const Eigen::Index n = std::min<Eigen::Index>(n_all, params_.max_bearings);
  Eigen::VectorXd x(n), y(n), bearing(n);
  for (Eigen::Index k = 0; k < n; ++k) {
    const Eigen::Index src =
        n == n_all ? k : static_cast<Eigen::Index>(std::llround(
                             static_cast<double>(k) * static_cast<double>(n_all - 1) /
                             static_cast<double>(n - 1)));
    x[k] = x_all[src];
    y[k] = y_all[src];
    bearing[k] = bearing_all[src];
  }
  SourceEstimate est;
  est.bearings_used = static_cast<int>(n);
  if (n == 0) {
    est.reason = "too_few_bearings";
    return est;
  }
  est.kind = EstimateKind::Direction;
  est.bearing = median_direction(bearing, circular_mean(bearing));
  if (n < 3) {
    est.reason = "too_few_bearings";
    return est;
  }
  // 'Has the global direction changed enough?' (Table I). The max-min of raw bearings would be
  // dominated by noise, so compare the robust directions of the oldest and newest thirds.
  const Eigen::Index third = std::max<Eigen::Index>(1, n / 3);
  est.bearing_spread = std::abs(wrap_angle(median_direction(bearing.tail(third), est.bearing) -
                                           median_direction(bearing.head(third), est.bearing)));
  if (est.bearing_spread < params_.min_bearing_spread_deg * kDeg) {
    est.reason = "bearings_parallel";
    return est;
  }

  // Table I-4: cross points of all valid pairs.
  const Eigen::Matrix2Xd pts = cross_points(x, y, bearing);
  const Eigen::Index kpts = pts.cols();
  est.cross_points = static_cast<int>(kpts);
  if (kpts < std::max(3, params_.min_cross_points)) {
    est.reason = "too_few_cross_points";
    return est;
  }

  // Table I-5..7 as least trimmed squares: from a start (i0 = 3 random points, the coordinate-
  // wise median, or the caller's previous estimate), concentrate on the h = trim*K points of
  // least mean squared error about their mean (each step cannot raise the MSE), keep the best
  // start, then grow i with every point within the robust radius.
  const Eigen::Index h = std::max<Eigen::Index>(
      3, static_cast<Eigen::Index>(std::ceil(params_.trim * static_cast<double>(kpts))));
  std::mt19937_64 rng(params_.seed ^ (salt * 0x9E3779B97F4A7C15ULL));
  std::uniform_int_distribution<Eigen::Index> pick(0, kpts - 1);
  Eigen::ArrayXd d2(kpts);
  std::vector<double> scratch(static_cast<size_t>(kpts));
  // Squared radius holding the h nearest points of `centre` (fills d2).
  auto radius2 = [&](const Eigen::Vector2d& centre) {
    d2 = (pts.colwise() - centre).colwise().squaredNorm().transpose().array();
    std::copy(d2.data(), d2.data() + kpts, scratch.begin());
    std::nth_element(scratch.begin(), scratch.begin() + (h - 1), scratch.end());
    return scratch[static_cast<size_t>(h - 1)];
  };
  auto concentrate = [&](Eigen::Vector2d centre, int max_steps, double& mse) {
    mse = std::numeric_limits<double>::infinity();
    for (int step = 0; step < max_steps; ++step) {
      const double r2 = radius2(centre);
      Eigen::Vector2d sum = Eigen::Vector2d::Zero();
      double sum2 = 0.0;
      Eigen::Index count = 0;
      for (Eigen::Index k = 0; k < kpts; ++k) {
        if (d2[k] <= r2) {
          sum += pts.col(k);
          sum2 += pts.col(k).squaredNorm();
          ++count;
        }
      }
      const Eigen::Vector2d next = sum / static_cast<double>(count);
      mse = sum2 / static_cast<double>(count) - next.squaredNorm();
      // C-steps can creep by sub-millimetre steps for many iterations; 1 mm is converged.
      const bool converged = (next - centre).squaredNorm() < 1e-6;
      centre = next;
      if (converged) break;
    }
    return centre;
  };
  std::vector<Eigen::Vector2d> starts;
  if (warm_start && warm_start->allFinite()) starts.push_back(*warm_start);
  {
    std::vector<double> cx;
    for (int r = 0; r < 2; ++r) {
      for (Eigen::Index k = 0; k < kpts; ++k) scratch[static_cast<size_t>(k)] = pts(r, k);
      std::nth_element(scratch.begin(), scratch.begin() + kpts / 2, scratch.end());
      cx.push_back(scratch[static_cast<size_t>(kpts / 2)]);
    }
    starts.emplace_back(cx[0], cx[1]);
  }
  for (int start = 0; start < params_.ransac_starts; ++start) {
    Eigen::Index i0 = pick(rng), i1 = pick(rng), i2 = pick(rng);
    while (i1 == i0) i1 = pick(rng);
    while (i2 == i0 || i2 == i1) i2 = pick(rng);
    starts.emplace_back((pts.col(i0) + pts.col(i1) + pts.col(i2)) / 3.0);
  }
  // As FAST-LTS: two C-steps per start rank the starts; only the best is run to convergence.
  Eigen::Vector2d best = starts.front();
  double best_mse = std::numeric_limits<double>::infinity();
  for (const Eigen::Vector2d& start : starts) {
    double mse;
    const Eigen::Vector2d c = concentrate(start, 2, mse);
    if (mse < best_mse) {
      best_mse = mse;
      best = c;
    }
  }
  best = concentrate(best, 12, best_mse);
  // Grow i: the radius holding h points gives a robust scale (chi2_2 quantile at `trim`).
  const double q = params_.trim < 1.0 ? -2.0 * std::log(1.0 - params_.trim) : 6.0;
  const double scale2 = radius2(best) / q;
  const double cut2 = params_.inlier_cutoff * params_.inlier_cutoff * scale2;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  int inl = 0;
  for (Eigen::Index k = 0; k < kpts; ++k) {
    if (d2[k] <= cut2) {
      mean += pts.col(k);
      ++inl;
    }
  }
  mean /= static_cast<double>(std::max(inl, 1));
  est.cross_point_mean = mean;
  est.inlier_cross_points = inl;

  // Inlier bearings: rays whose angular residual to the RANSAC point is consistent with noise.
  // The refinement and the covariance use every bearing of the window (the subsample only bounds
  // the pair count).
  return finish(est, x_all, y_all, bearing_all, mean);
}

SourceEstimate& RansacTriangulator::finish(SourceEstimate& est,
                                           const Eigen::Ref<const Eigen::VectorXd>& x,
                                           const Eigen::Ref<const Eigen::VectorXd>& y,
                                           const Eigen::Ref<const Eigen::VectorXd>& bearing,
                                           const Eigen::Vector2d& mean) const {
  const Eigen::Index n = bearing.size();
  const double floor = params_.bearing_noise_floor_deg * kDeg;
  std::vector<char> use(static_cast<size_t>(n), 1);
  Eigen::ArrayXd res(n);
  auto residuals = [&](const Eigen::Vector2d& s) {
    for (Eigen::Index k = 0; k < n; ++k) {
      res[k] = wrap_angle(bearing[k] - std::atan2(s.y() - y[k], s.x() - x[k]));
    }
  };
  auto select = [&](double sigma) {
    int count = 0;
    for (Eigen::Index k = 0; k < n; ++k) {
      use[static_cast<size_t>(k)] = std::abs(res[k]) <= params_.bearing_inlier_sigmas * sigma;
      count += use[static_cast<size_t>(k)];
    }
    return count;
  };
  auto robust_sigma = [&]() {
    std::vector<double> a(static_cast<size_t>(n));
    for (Eigen::Index k = 0; k < n; ++k) a[static_cast<size_t>(k)] = std::abs(res[k]);
    std::nth_element(a.begin(), a.begin() + n / 2, a.end());
    return std::max(floor, 1.4826 * a[static_cast<size_t>(n / 2)]);
  };
  Eigen::Vector2d s = mean;
  residuals(s);
  int n_in = select(robust_sigma());
  // Bearing-only least squares from the RANSAC point, on the inlier bearings (also in the
  // paper mode, where it only serves the covariance). Two rounds: refine, re-select, refine.
  for (int round = 0; round < 2 && n_in >= 3; ++round) {
    Eigen::Vector2d trial = s;
    if (!refine_position(x, y, bearing, use, params_.max_range, trial)) break;
    s = trial;
    residuals(s);
    n_in = select(robust_sigma());
  }
  // Fisher information of the bearings about s, with sigma^2 from the inlier residuals
  // (unbiased: n - 2 for the two fitted coordinates).
  Eigen::Matrix2d info = Eigen::Matrix2d::Zero();
  double sse = 0.0;
  bool behind = false;
  for (Eigen::Index k = 0; k < n; ++k) {
    if (!use[static_cast<size_t>(k)]) continue;
    const double dx = s.x() - x[k], dy = s.y() - y[k];
    const double r2 = dx * dx + dy * dy;
    const Eigen::Vector2d jac(-dy / r2, dx / r2);
    info.noalias() += jac * jac.transpose();
    sse += res[k] * res[k];
    behind = behind || (dx * std::cos(bearing[k]) + dy * std::sin(bearing[k]) <= 0.0);
  }
  est.inlier_bearings = n_in;
  if (n_in < 3 || info.determinant() <= 1e-12 * info.squaredNorm()) {
    est.reason = "unreliable_position";
    return est;
  }
  const double sigma2 = std::max(floor * floor, sse / std::max(1, n_in - 2));
  est.bearing_noise = std::sqrt(sigma2);
  Eigen::Matrix2d cov = sigma2 * info.inverse();
  // The paper's estimate (refine = false) is the cross-point mean, which is biased at long
  // range; its deviation from the least-squares point is added as a bias term.
  const Eigen::Vector2d reported = params_.refine ? s : mean;
  const Eigen::Vector2d bias = reported - s;
  cov.noalias() += bias * bias.transpose();
  est.position = reported;
  est.covariance = cov;
  const double range = std::hypot(reported.x() - x[n - 1], reported.y() - y[n - 1]);
  if (behind || range > params_.max_range) {
    est.reason = "out_of_range";
    return est;
  }
  const double major = 0.5 * (cov.trace() + std::sqrt(std::pow(cov(0, 0) - cov(1, 1), 2) +
                                                      4.0 * cov(0, 1) * cov(0, 1)));
  if (!(std::sqrt(major) <= params_.max_position_std) ||
      !(std::sqrt(major) <= params_.max_relative_std * range)) {
    est.reason = "unreliable_position";
    return est;
  }
  est.kind = EstimateKind::Position;
  est.reason.clear();
  return est;
}

}  // namespace soundmap
