// soundmap._core: thin pybind11 glue over the C++ audition core. Numpy in, numpy out. The
// robot (MRPT, OMPL) is soundmap._robot (module_robot.cpp).
#include "bindings.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "soundmap C++ core (DSBF, MLF, FBS, PCMs, tracking, triangulation, chain)";
  soundmap::bindings::bind_array(m);
  soundmap::bindings::bind_pcms(m);
  soundmap::bindings::bind_robot_params(m);
  soundmap::bindings::bind_mapping(m);
  soundmap::bindings::bind_frontend(m);
  soundmap::bindings::bind_chain(m);
}
