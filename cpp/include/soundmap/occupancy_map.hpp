// Occupancy grid maps (paper V-A, VI-A: a binary 190 x 115 px map at 0.1 m/px), read from and written
// to the ROS map_server format (YAML + 8-bit PGM). The localizer (MRPT) and the planner (OMPL/Boost)
// both take this one plain value type.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace soundmap {

/// A 2-D grid in the map frame. Cell (ix, iy) spans x in [origin_x + ix r, origin_x + (ix+1) r) and
/// y likewise; row iy = 0 is the *lowest* y (image files store the top row first, the loaders flip).
/// Cell values follow ROS nav_msgs/OccupancyGrid: 0 free, 100 occupied, -1 unknown.
class OccupancyMap {
 public:
  static constexpr std::int8_t kFree = 0;
  static constexpr std::int8_t kOccupied = 100;
  static constexpr std::int8_t kUnknown = -1;
  /// Stated limits (python/soundmap/limits.py holds the same numbers, docs/robustness.md lists
  /// them): the most cells a map may have (the filter works on a 4x supersampled copy), the
  /// finest and coarsest resolution (m per cell) and the widest inflation disc (cells).
  static constexpr long long kMaxCells = 1'000'000;
  static constexpr double kMinResolution = 0.01;
  static constexpr double kMaxResolution = 100.0;
  static constexpr int kMaxInflationCells = 500;

  OccupancyMap() = default;
  /// Throws std::invalid_argument on a non-positive size/resolution, a cell count mismatch or a
  /// size beyond kMaxCells.
  OccupancyMap(int width, int height, double resolution, double origin_x, double origin_y,
               std::vector<std::int8_t> cells);
  /// From a height x width matrix of ROS values, row 0 = lowest y.
  static OccupancyMap from_matrix(const Eigen::Matrix<std::int8_t, Eigen::Dynamic, Eigen::Dynamic,
                                                      Eigen::RowMajor>& cells,
                                  double resolution, double origin_x, double origin_y);

  /// Reads a map_server YAML (image, resolution, origin, negate, occupied_thresh, free_thresh) and
  /// its PGM image (binary P5 or ASCII P2). Throws std::runtime_error naming the file and the fix.
  static OccupancyMap load_ros(const std::string& yaml_path);
  /// Writes YAML + PGM the way map_saver does (free 254, occupied 0, unknown 205); the PGM goes
  /// next to the YAML with the same stem.
  void save_ros(const std::string& yaml_path) const;

  int width() const { return width_; }
  int height() const { return height_; }
  double resolution() const { return resolution_; }
  double origin_x() const { return origin_x_; }
  double origin_y() const { return origin_y_; }
  double x_max() const { return origin_x_ + width_ * resolution_; }
  double y_max() const { return origin_y_ + height_ * resolution_; }
  const std::vector<std::int8_t>& cells() const { return cells_; }

  bool inside(int ix, int iy) const { return ix >= 0 && iy >= 0 && ix < width_ && iy < height_; }
  std::int8_t at(int ix, int iy) const { return cells_[static_cast<std::size_t>(iy) * width_ + ix]; }
  /// Free means known-free; outside the grid counts as occupied.
  bool is_free(int ix, int iy) const { return inside(ix, iy) && at(ix, iy) == kFree; }
  int cell_x(double x) const;
  int cell_y(double y) const;
  /// Is the map-frame point in a known-free cell?
  bool is_free_point(double x, double y) const { return is_free(cell_x(x), cell_y(y)); }
  Eigen::Vector2d cell_centre(int ix, int iy) const {
    return {origin_x_ + (ix + 0.5) * resolution_, origin_y_ + (iy + 0.5) * resolution_};
  }
  /// Everything not known-free grown by `radius` metres (a disc): the configuration space of a
  /// round robot (paper IV-B plans in it).
  OccupancyMap inflated(double radius) const;

 private:
  int width_ = 0;
  int height_ = 0;
  double resolution_ = 0.1;
  double origin_x_ = 0.0;
  double origin_y_ = 0.0;
  std::vector<std::int8_t> cells_;
};

}  // namespace soundmap
