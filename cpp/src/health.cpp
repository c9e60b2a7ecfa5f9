#include "soundmap/health.hpp"

namespace soundmap {

Eigen::VectorXd channel_power(
    const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>,
                     0, Eigen::OuterStride<>>& hop) {
  Eigen::VectorXd out(hop.rows());
  const Eigen::Index n = hop.cols();
  for (Eigen::Index m = 0; m < hop.rows(); ++m) {
    const float* x = hop.row(m).data();
    // Four partial sums: the loop vectorizes without -ffast-math (fixed order, deterministic).
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    Eigen::Index i = 0;
    for (; i + 4 <= n; i += 4) {
      s0 += static_cast<double>(x[i]) * x[i];
      s1 += static_cast<double>(x[i + 1]) * x[i + 1];
      s2 += static_cast<double>(x[i + 2]) * x[i + 2];
      s3 += static_cast<double>(x[i + 3]) * x[i + 3];
    }
    for (; i < n; ++i) s0 += static_cast<double>(x[i]) * x[i];
    out[m] = n > 0 ? ((s0 + s1) + (s2 + s3)) / static_cast<double>(n) : 0.0;
  }
  return out;
}

}  // namespace soundmap
