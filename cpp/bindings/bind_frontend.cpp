#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "soundmap/dsbf.hpp"
#include "soundmap/fbs.hpp"
#include "soundmap/frontend.hpp"
#include "soundmap/spatial_spectrum.hpp"
#include "soundmap/mlf.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

void bind_frontend(py::module_& m) {
  bind_params<DsbfParams>(m, "DsbfParams");
  bind_params<MlfParams>(m, "MlfParams");
  bind_params<BackgroundParams>(m, "BackgroundParams");
  bind_params<FrontEndParams>(m, "FrontEndParams");
  m.def("spatial_spectrum_methods", &spatial_spectrum_methods,
        "names of the registered spatial-spectrum methods (frontend.spatial_spectrum), default first");

  bind_fields<SpatialSpectrum>(m, "SpatialSpectrum");
  bind_fields<Detection>(m, "Detection");
  bind_fields<MlfCandidate>(m, "MlfCandidate");
  bind_fields<FrameResult>(m, "FrameResult");

  py::class_<Dsbf>(m, "Dsbf")
      .def(py::init<const ArrayGeometry&, const DsbfParams&>(), py::arg("geometry"),
           py::arg("params") = DsbfParams{})
      .def_property_readonly("bands", &Dsbf::bands)
      .def_property_readonly("directions", &Dsbf::directions)
      .def_property_readonly("symmetric", &Dsbf::symmetric)
      .def_property_readonly("band_weights", &Dsbf::band_weights)
      .def("band_bins", &Dsbf::band_bins)
      .def("scan_directions", &Dsbf::scan_directions)
      .def("spectrum", py::overload_cast<const Spectra&>(&Dsbf::spectrum, py::const_),
           py::arg("spectra"), "mics x bins complex64 -> SpatialSpectrum")
      .def("direct_band_power", &Dsbf::direct_band_power)
      .def("point_source", &Dsbf::point_source, py::arg("azimuth_deg"))
      .def("enhance", &Dsbf::enhance, py::arg("spectra"), py::arg("azimuths_deg"));

  py::class_<FrontEnd>(m, "FrontEnd")
      .def(py::init<const ArrayGeometry&, const FrontEndParams&>(), py::arg("geometry"),
           py::arg("params") = FrontEndParams{})
      // C-order float32 frames (numpy's default) take the row overload: no copy on the way in.
      .def("process", &FrontEnd::process_rows, py::arg("frame"), py::arg("t") = 0.0,
           py::call_guard<py::gil_scoped_release>())
      .def("process", &FrontEnd::process, py::arg("frame"), py::arg("t") = 0.0,
           py::call_guard<py::gil_scoped_release>())
      .def("process_spectra", &FrontEnd::process_spectra, py::arg("spectra"), py::arg("t") = 0.0,
           py::call_guard<py::gil_scoped_release>())
      .def("process_recording", &FrontEnd::process_recording, py::arg("samples"),
           py::call_guard<py::gil_scoped_release>(),
           "mics x samples float32 -> [FrameResult] for every full frame (loops in C++)")
      .def("reset", &FrontEnd::reset,
           "forget the background and spectrum history: a new stream of frames")
      .def("turned", &FrontEnd::turned, py::arg("radians"),
           "the array turned by this angle (rad, counter-clockwise) since the previous frame: "
           "the spectra kept for frontend.spectrum_frames > 1 turn with it")
      .def_property_readonly("background",
                             [](const FrontEnd& f) { return f.background().level(); },
                             "the tracked background level per band (empty before a frame)")
      .def_property_readonly("stft", &FrontEnd::stft, py::return_value_policy::reference_internal)
      .def_property_readonly("dsbf", &FrontEnd::dsbf, py::return_value_policy::reference_internal)
      .def("explain",
           [](const FrontEnd& f, const SpatialSpectrum& s, const Eigen::VectorXf& floor) {
             return f.mlf().explain(s, floor);
           },
           py::arg("spectrum"), py::arg("background") = Eigen::VectorXf(),
           "MLF's examined peaks of this spatial spectrum and why each was kept or dropped")
      .def_property_readonly("spatial_spectrum",
                             [](const FrontEnd& f) { return std::string(f.spatial_spectrum().name()); });

  m.def("frequency_band_selection",
        [](const Eigen::MatrixXcf& enhanced) {
          const Separation s = FrequencyBandSelector::select(enhanced);
          return py::make_tuple(s.separated, s.owner);
        },
        py::arg("enhanced"), "n_det x bins enhanced spectra -> (separated, owner per bin)");
}

}  // namespace soundmap::bindings
