// soundmap._core: thin pybind11 glue over the C++ core. Numpy in, numpy out.
#include "bindings.hpp"

PYBIND11_MODULE(_core, m) {
  m.doc() = "soundmap C++ core (DSBF, MLF, FBS, PCMs, tracking, triangulation, robot)";
  soundmap::bindings::bind_array(m);
  soundmap::bindings::bind_pcms(m);
  soundmap::bindings::bind_robot(m);
  soundmap::bindings::bind_mapping(m);
  soundmap::bindings::bind_frontend(m);
  soundmap::bindings::bind_chain(m);
}
