// The robot (paper IV-A, IV-B): occupancy maps, MRPT particle-filter localization, A*/OMPL
// planning with curvature-polynomial trajectories. Thin glue; numpy in/out. This is the module
// soundmap._robot (module_robot.cpp), the only one that maps MRPT and OMPL; the params structs
// it takes (LaserConfig, LocalizationConfig, PlanningConfig) are bound in soundmap._core
// (bind_robot_params.cpp) so that the config schema loads without them.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "soundmap/localization.hpp"
#include "soundmap/occupancy_map.hpp"
#include "soundmap/planning.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

using CellMatrix = Eigen::Matrix<std::int8_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

void bind_robot(py::module_& m) {
  py::register_exception<PlanningError>(m, "PlanningError", PyExc_ValueError);

  py::class_<OccupancyMap>(m, "OccupancyMap")
      .def(py::init([](const CellMatrix& cells, double resolution, double ox, double oy) {
             return OccupancyMap::from_matrix(cells, resolution, ox, oy);
           }),
           py::arg("cells"), py::arg("resolution"), py::arg("origin_x"), py::arg("origin_y"),
           "cells: (height, width) int8, row 0 = lowest y; 0 free, 100 occupied, -1 unknown")
      .def_static("load_ros", &OccupancyMap::load_ros, py::arg("yaml_path"))
      .def("save_ros", &OccupancyMap::save_ros, py::arg("yaml_path"))
      .def_property_readonly("width", &OccupancyMap::width)
      .def_property_readonly("height", &OccupancyMap::height)
      .def_property_readonly("resolution", &OccupancyMap::resolution)
      .def_property_readonly("origin_x", &OccupancyMap::origin_x)
      .def_property_readonly("origin_y", &OccupancyMap::origin_y)
      .def_property_readonly("cells",
                             [](const OccupancyMap& o) {
                               return CellMatrix(Eigen::Map<const CellMatrix>(o.cells().data(), o.height(), o.width()));
                             })
      .def("is_free_point", &OccupancyMap::is_free_point, py::arg("x"), py::arg("y"))
      .def("inflated", &OccupancyMap::inflated, py::arg("radius"));

  bind_fields<PoseEstimate>(m, "PoseEstimate")
      .def_property_readonly("health", [](const PoseEstimate& e) { return std::string(to_string(e.health)); });

  py::class_<ParticleFilterLocalizer>(m, "ParticleFilterLocalizer")
      .def(py::init<const OccupancyMap&, LocalizationConfig>(), py::arg("map"), py::arg("config") = LocalizationConfig{})
      .def("init_pose", &ParticleFilterLocalizer::init_pose, py::arg("mean"), py::arg("cov"))
      .def("init_global", &ParticleFilterLocalizer::init_global)
      .def("step", &ParticleFilterLocalizer::step, py::arg("odometry"), py::arg("ranges"), py::arg("t") = 0.0,
           py::call_guard<py::gil_scoped_release>())
      .def("particles", &ParticleFilterLocalizer::particles);

  m.def(
      "simulate_sensors",
      [](const OccupancyMap& map, const Eigen::MatrixX3d& poses, const LaserConfig& laser, double sxy, double sphi,
         unsigned seed) {
        auto d = simulate_sensors(map, poses, laser, sxy, sphi, seed);
        return py::make_tuple(d.odometry, d.scans);
      },
      py::arg("map"), py::arg("poses"), py::arg("laser"), py::arg("odom_std_xy"), py::arg("odom_std_phi_deg"),
      py::arg("seed"), "-> (odometry (N,3), scans (N, rays))");
  m.def("pose_difference", &pose_difference, py::arg("a"), py::arg("b"));
  m.def("global_planners", &global_planners,
        "names of the registered global planners (planning.global_planner), default first");

  bind_fields<Trajectory>(m, "Trajectory");

  m.def("plan_trajectory", &plan_trajectory, py::arg("map"), py::arg("start"), py::arg("goals"),
        py::arg("config") = PlanningConfig{}, py::call_guard<py::gil_scoped_release>());
  m.def(
      "astar_grid_path",
      [](const OccupancyMap& inflated, const Eigen::Vector2d& s, const Eigen::Vector2d& g) {
        double len = 0;
        auto p = astar_grid_path(inflated, s, g, &len);
        return py::make_tuple(p, len);
      },
      py::arg("inflated"), py::arg("start"), py::arg("goal"), "-> (list of points, length m)");
  m.def("ompl_rrt_connect", &ompl_rrt_connect, py::arg("inflated"), py::arg("start"), py::arg("goal"),
        py::arg("time_limit") = 1.0, py::arg("seed") = 0u);
  m.def("ompl_simplify", &ompl_simplify, py::arg("inflated"), py::arg("path"), py::arg("seed") = 0u);
}

}  // namespace soundmap::bindings
