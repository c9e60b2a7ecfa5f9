// soundmap._robot: the robot (occupancy map, MRPT particle filter, A*/OMPL planning), apart
// from soundmap._core so that the audition chain never maps MRPT or OMPL (issue #14). Its
// params structs are soundmap._core's types: import _core first so they are registered.
#include "bindings.hpp"

PYBIND11_MODULE(_robot, m) {
  m.doc() = "soundmap C++ robot: occupancy map, MRPT particle-filter localization, A*/OMPL planning";
  pybind11::module_::import("soundmap._core");
  soundmap::bindings::bind_robot(m);
}
