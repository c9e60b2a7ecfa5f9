// The robot's params structs (LaserConfig, LocalizationConfig, PlanningConfig), bound in
// soundmap._core: the config schema is generated from them, and a run with poses given must
// not load soundmap._robot (MRPT, OMPL). The structs are header-only; nothing here links the
// robot library.
#include "bindings.hpp"
#include "soundmap/localization.hpp"
#include "soundmap/planning.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

void bind_robot_params(py::module_& m) {
  bind_params<LaserConfig>(m, "LaserConfig");
  bind_params<LocalizationConfig>(m, "LocalizationConfig");
  bind_params<PlanningConfig>(m, "PlanningConfig");
}

}  // namespace soundmap::bindings
