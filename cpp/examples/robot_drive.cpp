// robot_drive: the robot of paper IV-A/IV-B end to end in C++. Plans a tour of a map (A* + OMPL +
// curvature polynomials), simulates odometry and laser along it (MRPT), localizes with the MRPT
// particle filter, prints the RMSE and writes <out>/drive.csv and <out>/drive.png (map, planned
// path, true and estimated poses).
//
//   robot_drive MAP.yaml OUT_DIR [--global] [--seconds S]
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mrpt/img/CImage.h>
#include <string>

#include "soundmap/localization.hpp"
#include "soundmap/planning.hpp"

using namespace soundmap;

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s MAP.yaml OUT_DIR [--global] [--seconds S]\n", argv[0]);
    return 2;
  }
  bool global = false;
  double seconds = 1e9;
  for (int i = 3; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--global")) global = true;
    else if (!std::strcmp(argv[i], "--seconds") && i + 1 < argc) seconds = std::atof(argv[++i]);
  }
  try {
    const auto map = OccupancyMap::load_ros(argv[1]);
    const std::string out = argv[2];
    std::filesystem::create_directories(out);
    // The paper-room tour (goals chosen by hand, as in paper VI-A); other maps get their centre.
    const Eigen::Vector3d start(-7.0, -3.5, 0.0);
    const std::vector<Eigen::Vector2d> goals{{-1.5, -2.5}, {5.0, 0.5}, {0.0, 3.0}, {-7.0, 3.0}};
    const auto tr = plan_trajectory(map, start, goals);
    // Localize at 10 Hz: every second sample of the 20 Hz trajectory.
    const int stride = 2;
    int n = static_cast<int>(tr.t.size() + stride - 1) / stride;
    if (seconds * 10 + 1 < n) n = static_cast<int>(seconds * 10) + 1;
    Eigen::MatrixX3d truth(n, 3);
    for (int k = 0; k < n; ++k) truth.row(k) << tr.x[k * stride], tr.y[k * stride], tr.theta[k * stride];
    LocalizationConfig cfg;
    const auto data = simulate_sensors(map, truth, cfg.laser, cfg.odom_std_xy, cfg.odom_std_phi_deg, 1);
    ParticleFilterLocalizer loc(map, cfg);
    if (global) loc.init_global();
    else loc.init_pose(truth.row(0).transpose(), Eigen::Vector3d(0.01, 0.01, 0.003).asDiagonal());
    Eigen::MatrixX3d est(n, 3);
    est.row(0) = truth.row(0);
    double se = 0, sh = 0;
    std::ofstream csv(out + "/drive.csv");
    csv << "t,true_x,true_y,true_theta,x,y,theta,std_x,std_y,std_theta,particles\n";
    for (int k = 1; k < n; ++k) {
      const auto e = loc.step(data.odometry.row(k).transpose(), data.scans.row(k).transpose(), 0.1 * k);
      est.row(k) = e.mean.transpose();
      se += (e.mean.head<2>() - truth.row(k).head<2>().transpose()).squaredNorm();
      sh += std::pow(std::atan2(std::sin(e.mean.z() - truth(k, 2)), std::cos(e.mean.z() - truth(k, 2))), 2);
      csv << 0.1 * k << "," << truth(k, 0) << "," << truth(k, 1) << "," << truth(k, 2) << "," << e.mean.x() << ","
          << e.mean.y() << "," << e.mean.z() << "," << std::sqrt(e.cov(0, 0)) << "," << std::sqrt(e.cov(1, 1)) << ","
          << std::sqrt(e.cov(2, 2)) << "," << e.particles << "\n";
    }
    std::printf("planned %.2f m (grid A* %.2f m) in %.1f s, mean %.3f m/s; localized %d steps: RMSE %.4f m, %.3f deg\n",
                tr.length, tr.grid_path_length, tr.t[tr.t.size() - 1], tr.length / tr.t[tr.t.size() - 1], n - 1,
                std::sqrt(se / std::max(1, n - 1)), std::sqrt(sh / std::max(1, n - 1)) * 180.0 / 3.14159265358979);

    // Picture: 4 px per cell, image row 0 = highest y.
    const int s = 4, W = map.width() * s, H = map.height() * s;
    mrpt::img::CImage img(W, H, mrpt::img::CH_RGB);
    img.filledRectangle(0, 0, W - 1, H - 1, mrpt::img::TColor(255, 255, 255));
    for (int iy = 0; iy < map.height(); ++iy)
      for (int ix = 0; ix < map.width(); ++ix) {
        const auto v = map.at(ix, iy);
        if (v == OccupancyMap::kFree) continue;
        const int c = v == OccupancyMap::kOccupied ? 0 : 190;
        img.filledRectangle(ix * s, H - (iy + 1) * s, ix * s + s - 1, H - iy * s - 1, mrpt::img::TColor(c, c, c));
      }
    auto px = [&](double x, double y) {
      return std::pair<int, int>(static_cast<int>((x - map.origin_x()) / map.resolution() * s),
                                 H - 1 - static_cast<int>((y - map.origin_y()) / map.resolution() * s));
    };
    auto polyline = [&](auto get, int count, mrpt::img::TColor col, int width) {
      for (int k = 1; k < count; ++k) {
        const auto [x0, y0] = px(get(k - 1).x(), get(k - 1).y());
        const auto [x1, y1] = px(get(k).x(), get(k).y());
        img.line(x0, y0, x1, y1, col, width);
      }
    };
    polyline([&](int k) { return Eigen::Vector2d(tr.grid_path.row(k).transpose()); }, static_cast<int>(tr.grid_path.rows()),
             mrpt::img::TColor(160, 160, 160), 1);
    polyline([&](int k) { return Eigen::Vector2d(tr.x[k], tr.y[k]); }, static_cast<int>(tr.t.size()),
             mrpt::img::TColor(40, 90, 220), 1);
    polyline([&](int k) { return Eigen::Vector2d(truth(k, 0), truth(k, 1)); }, n, mrpt::img::TColor(40, 170, 40), 3);
    polyline([&](int k) { return Eigen::Vector2d(est(k, 0), est(k, 1)); }, n, mrpt::img::TColor(220, 30, 30), 1);
    for (Eigen::Index i = 0; i < tr.subgoals.rows(); ++i) {
      const auto [x, y] = px(tr.subgoals(i, 0), tr.subgoals(i, 1));
      img.drawCircle(x, y, 5, mrpt::img::TColor(40, 90, 220), 2);
    }
    if (!img.saveToFile(out + "/drive.png")) throw std::runtime_error("cannot write " + out + "/drive.png");
    std::printf("wrote %s/drive.csv and %s/drive.png (grey A* path, blue plan + subgoals, green truth, red estimate)\n",
                out.c_str(), out.c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "robot_drive: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
