#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "soundmap/array.hpp"
#include "soundmap/stft.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

void bind_array(py::module_& m) {
  m.attr("SPEED_OF_SOUND") = kSpeedOfSound;

  py::class_<ArrayGeometry>(m, "ArrayGeometry")
      .def(py::init<std::string, Eigen::Matrix3Xd>(), py::arg("name"), py::arg("mics"),
           "mics: 3 x M positions (m, robot frame)")
      .def_property_readonly("name", &ArrayGeometry::name)
      .def_property_readonly("mics", &ArrayGeometry::mics)
      .def_property_readonly("size", &ArrayGeometry::size)
      .def("centre", &ArrayGeometry::centre)
      .def("horizontal_radius", &ArrayGeometry::horizontal_radius)
      .def("aperture", &ArrayGeometry::aperture);

  bind_params<StftParams>(m, "StftParams");

  py::class_<Stft>(m, "Stft")
      .def(py::init<int, const StftParams&>(), py::arg("channels"),
           py::arg("params") = StftParams{})
      .def_property_readonly("channels", &Stft::channels)
      .def_property_readonly("bins", &Stft::bins)
      .def_property_readonly("window", &Stft::window)
      .def("bin_frequency", &Stft::bin_frequency)
      .def("forward",
           py::overload_cast<const Eigen::Ref<const Eigen::MatrixXf>&>(&Stft::forward, py::const_),
           py::arg("frame"), "channels x frame_length float32 -> channels x bins complex64")
      .def("inverse", &Stft::inverse, py::arg("spectrum"));
}

}  // namespace soundmap::bindings
