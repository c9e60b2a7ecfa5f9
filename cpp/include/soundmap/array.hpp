// Microphone-array geometry (paper V-B): mic positions in the robot frame.
#pragma once

#include <Eigen/Core>
#include <string>

namespace soundmap {

/// Speed of sound used throughout (m/s, ~20 °C air).
inline constexpr double kSpeedOfSound = 343.0;

/// Mic positions in metres, robot frame (x forward, y left, z up): one column per mic.
class ArrayGeometry {
 public:
  ArrayGeometry() = default;
  /// Throws std::invalid_argument on fewer than 2 mics, non-finite or duplicate positions.
  ArrayGeometry(std::string name, Eigen::Matrix3Xd mics);

  const std::string& name() const { return name_; }
  const Eigen::Matrix3Xd& mics() const { return mics_; }
  int size() const { return static_cast<int>(mics_.cols()); }
  /// Geometric centre of the mics; delays are referenced to it.
  Eigen::Vector3d centre() const { return mics_.rowwise().mean(); }
  /// Largest horizontal distance of a mic from the centre (m).
  double horizontal_radius() const;
  /// Largest distance between two mics (m).
  double aperture() const;

 private:
  std::string name_;
  Eigen::Matrix3Xd mics_;
};

}  // namespace soundmap
