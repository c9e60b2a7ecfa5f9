#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include "bindings.hpp"
#include "soundmap/pcms.hpp"
#include "soundmap/pcms_io.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

void bind_pcms(py::module_& m) {
  bind_params<BinarizerParams>(m, "BinarizerParams");

  py::class_<SpectrumBinarizer>(m, "SpectrumBinarizer")
      .def(py::init<const BinarizerParams&>(), py::arg("params") = BinarizerParams{})
      .def_property_readonly("dims", &SpectrumBinarizer::dims)
      .def_property_readonly("bands", &SpectrumBinarizer::bands)
      .def_property_readonly("centres", &SpectrumBinarizer::centres)
      .def("binarize", &SpectrumBinarizer::binarize, py::arg("magnitudes"),
           "(n, 513) float32 magnitudes -> (n, dims) float32 0/1");

  bind_fields<KMeansResult>(m, "KMeansResult");
  m.def("kmeans", &kmeans, py::arg("data"), py::arg("k"), py::arg("seed"),
        py::arg("max_iterations") = 50, "k-means++ seeded Lloyd k-means (fixed seed)");

  py::class_<PitchClusterMap>(m, "PitchClusterMap")
      .def(py::init<>())
      .def_readwrite("label", &PitchClusterMap::label)
      .def_readwrite("codebook", &PitchClusterMap::codebook)
      .def_readwrite("threshold", &PitchClusterMap::threshold)
      .def_readwrite("spread_mean", &PitchClusterMap::spread_mean)
      .def_readwrite("spread_std", &PitchClusterMap::spread_std)
      .def_static("train", &PitchClusterMap::train, py::arg("label"), py::arg("bits"),
                  py::arg("clusters"), py::arg("seed"), py::arg("threshold_sigmas"),
                  py::arg("probability_floor") = 0.01,
                  py::call_guard<py::gil_scoped_release>());

  bind_params<PcmsTrainingParams>(m, "PcmsTrainingParams");
  m.def("train_class_model", &train_class_model, py::arg("label"), py::arg("index"),
        py::arg("magnitudes"), py::arg("binarizer"), py::arg("training"),
        py::arg("probability_floor"), py::call_guard<py::gil_scoped_release>(),
        "class `index` of a model set from its (n, 513) float32 magnitudes above the silence "
        "floor: binarize, k-means with seed + 7919 index, threshold (ValueError naming the class "
        "if it is 'unknown' or has fewer frames than clusters)");
  m.def("spectrum_level_db", &spectrum_level_db, py::arg("power"),
        "RMS level (dBFS) of a frame from its Hann-windowed one-sided power spectrum");

  bind_params<DecisionParams>(m, "DecisionParams");

  py::class_<PcmsModelSet>(m, "PcmsModelSet")
      .def(py::init<const BinarizerParams&, std::vector<PitchClusterMap>, const DecisionParams&>(),
           py::arg("binarizer"), py::arg("models"), py::arg("decision") = DecisionParams{})
      .def_property_readonly("dims", [](const PcmsModelSet& s) { return s.binarizer().dims(); })
      .def_property_readonly("clusters", &PcmsModelSet::clusters)
      .def("set_decision", &PcmsModelSet::set_decision)
      .def(
          "identify",
          [](const PcmsModelSet& s, const Eigen::Ref<const Eigen::VectorXf>& mag) {
            if (mag.size() != s.binarizer().bins())
              throw std::invalid_argument("identify expects " +
                                          std::to_string(s.binarizer().bins()) + " bins");
            const Identification r = s.identify(mag.data());
            return py::make_tuple(r.model, r.nearest, r.distance, r.second, r.margin);
          },
          py::arg("magnitude"), "-> (model or -1, nearest, distance, second, margin)")
      .def(
          "identify_batch",
          [](const PcmsModelSet& s, const Eigen::Ref<const SpectrumRows>& mags) {
            std::vector<Identification> r;
            {
              py::gil_scoped_release release;
              r = s.identify_batch(mags);
            }
            const auto n = static_cast<py::ssize_t>(r.size());
            py::array_t<int> model(n), nearest(n);
            py::array_t<float> dist(n), margin(n);
            for (py::ssize_t i = 0; i < n; ++i) {
              model.mutable_at(i) = r[i].model;
              nearest.mutable_at(i) = r[i].nearest;
              dist.mutable_at(i) = r[i].distance;
              margin.mutable_at(i) = r[i].margin;
            }
            return py::make_tuple(model, nearest, dist, margin);
          },
          py::arg("magnitudes"), "(n, 513) -> (model, nearest, distance, margin) arrays")
      .def("time_identify", &PcmsModelSet::time_identify, py::arg("magnitudes"),
           py::arg("repeats") = 3, py::call_guard<py::gil_scoped_release>(),
           "mean seconds per identify() call, timed in C++")
      .def("distances", &PcmsModelSet::distances, py::arg("magnitudes"),
           py::call_guard<py::gil_scoped_release>());
  m.def("load_pcms_models", &load_pcms_models, py::arg("path"),
        "the PcmsModelSet of a .pcms file, read in C++ (as map_recording --models reads it)");
}

}  // namespace soundmap::bindings
