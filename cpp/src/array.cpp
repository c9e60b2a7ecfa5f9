#include "soundmap/array.hpp"

#include <stdexcept>
#include <string>

namespace soundmap {

ArrayGeometry::ArrayGeometry(std::string name, Eigen::Matrix3Xd mics)
    : name_(std::move(name)), mics_(std::move(mics)) {
  if (mics_.cols() < 2) {
    throw std::invalid_argument("array '" + name_ + "' needs at least 2 mics, got " +
                                std::to_string(mics_.cols()));
  }
  if (!mics_.allFinite()) {
    throw std::invalid_argument("array '" + name_ + "' has a non-finite mic coordinate");
  }
  // Two mics closer than 1 mm are the same mic entered twice.
  for (Eigen::Index i = 0; i < mics_.cols(); ++i) {
    for (Eigen::Index j = i + 1; j < mics_.cols(); ++j) {
      if ((mics_.col(i) - mics_.col(j)).norm() < 1e-3) {
        throw std::invalid_argument("array '" + name_ + "': mics " + std::to_string(i) + " and " +
                                    std::to_string(j) + " are at the same position");
      }
    }
  }
}

double ArrayGeometry::horizontal_radius() const {
  const Eigen::Matrix2Xd d = mics_.topRows<2>().colwise() - centre().head<2>();
  return d.colwise().norm().maxCoeff();
}

double ArrayGeometry::aperture() const {
  double best = 0.0;
  for (Eigen::Index i = 0; i < mics_.cols(); ++i) {
    best = std::max(best, (mics_.colwise() - mics_.col(i)).colwise().norm().maxCoeff());
  }
  return best;
}

}  // namespace soundmap
