// The audition chain (chain.hpp): one call per hop. Thin glue, numpy in and out.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "soundmap/chain.hpp"
#include "soundmap/health.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

void bind_chain(py::module_& m) {
  bind_params<ChainParams>(m, "ChainParams");
  bind_fields<Identification>(m, "Identification");
  bind_fields<ChainEstimate>(m, "ChainEstimate");
  bind_fields<ChainFrame>(m, "ChainFrame");

  // Channel health's per-hop levels (soundmap.health): a strided view of the frame's newest
  // hop is read in place.
  m.def("channel_power", &channel_power, py::arg("hop"),
        "mics x samples float32 -> mean square of each channel (float64)");
  py::class_<DelayCross>(m, "DelayCross")
      .def(py::init<const Eigen::MatrixX3d&, int, double, double, double>(), py::arg("mics"),
           py::arg("frame_length"), py::arg("sample_rate"), py::arg("f_min"), py::arg("f_max"))
      .def_property_readonly("bins", &DelayCross::bins, "the band's rfft bins")
      .def("residual", &DelayCross::residual, py::arg("frame"), py::arg("azimuth_deg"),
           py::arg("use"), py::call_guard<py::gil_scoped_release>(),
           "frame (mics x n float32), dominant azimuth (deg), mics in use -> mics x bins "
           "complex64 residual cross-spectra, or None (no one wavefront)")
      .def("gcc_peaks", &DelayCross::gcc_peaks, py::arg("cross"), py::arg("max_lag") = 4)
      .def("smooth_delays", &DelayCross::smooth_delays, py::arg("tau"), py::arg("ux"),
           py::arg("uy"), py::arg("use"));

  py::class_<AuditionChain>(m, "AuditionChain")
      .def(py::init<const ArrayGeometry&, const ChainParams&, PcmsModelSet>(),
           py::arg("geometry"), py::arg("params"), py::arg("models"))
      .def_property_readonly("next_time", &AuditionChain::next_time,
                             "time stamp of the frame the next hop completes (NaN: it only fills)")
      .def(
          "push",
          [](AuditionChain& c, const Eigen::Ref<const RowMatrixXf>& hop, double x, double y,
             double theta, bool trusted) { return c.push(hop, Pose2D{x, y, theta}, trusted); },
          py::arg("hop"), py::arg("x") = 0.0, py::arg("y") = 0.0, py::arg("theta") = 0.0,
          py::arg("trusted") = true, py::call_guard<py::gil_scoped_release>(),
          "one hop (mics x hop_length float32) and the pose at next_time -> ChainFrame or None")
      .def_property_readonly("frame", &AuditionChain::frame,
                             py::return_value_policy::reference_internal,
                             "the last full frame (mics x frame_length, all mics)")
      .def("exclude", &AuditionChain::exclude, py::arg("mics"),
           "leave these mics out from the next frame on (empty: use all)")
      .def_property_readonly("mics", &AuditionChain::mics)
      .def_property_readonly("map", &AuditionChain::map, py::return_value_policy::reference_internal)
      .def("set_walls", [](AuditionChain& c, const Eigen::Ref<const Eigen::MatrixXd>& w) {
        c.set_walls(walls_from_rows(w));
      }, py::arg("walls"), kWallsDoc)
      .def_property_readonly("frames", &AuditionChain::frames);
}

}  // namespace soundmap::bindings
