// Sound streams, RANSAC triangulation and the sound map (paper IV-C): thin glue, numpy in/out.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <optional>
#include <stdexcept>

#include "bindings.hpp"
#include "soundmap/pose_track.hpp"
#include "soundmap/sound_map.hpp"
#include "soundmap/source_map.hpp"
#include "soundmap/tracking.hpp"
#include "soundmap/triangulation.hpp"

namespace py = pybind11;

namespace soundmap::bindings {

namespace {

std::string kind_name(EstimateKind k) {
  switch (k) {
    case EstimateKind::Position:
      return "position";
    case EstimateKind::Direction:
      return "direction";
    default:
      return "none";
  }
}

}  // namespace

void bind_mapping(py::module_& m) {
  py::class_<PoseTrack>(m, "PoseTrack",
                        "Given array poses interpolated to frame times (pose_track.hpp)")
      .def(py::init<const std::vector<double>&, const std::vector<double>&,
                    const std::vector<double>&, const std::vector<double>&,
                    const std::vector<std::string>&>(),
           py::arg("t"), py::arg("x"), py::arg("y"), py::arg("theta"),
           py::arg("health") = std::vector<std::string>{})
      .def("__len__", &PoseTrack::size)
      .def_property_readonly("has_health", &PoseTrack::has_health)
      .def(
          "at",
          [](const PoseTrack& p, double t) {
            const Pose2D q = p.at(t);
            return py::make_tuple(q.x, q.y, q.theta);
          },
          py::arg("t"), "-> (x, y, theta); IndexError outside the covered times")
      .def("health_at", &PoseTrack::health_at, py::arg("t"))
      .def_property_readonly_static(
          "health_states", [](const py::object&) { return PoseTrack::health_states(); });

  bind_params<TrackingParams>(m, "TrackingParams");
  bind_params<TriangulationParams>(m, "TriangulationParams");
  bind_params<FusionParams>(m, "FusionParams");
  bind_params<LabelVoteParams>(m, "LabelVoteParams");
  m.def("vote_label", &vote_label, py::arg("votes"), py::arg("params") = LabelVoteParams{},
        "The map label of a stream's label votes (Table I-3): 'unknown' unless the winner has "
        "min_votes identified frames and min_ratio x the runner-up's.");

  bind_params<SourceMapParams>(m, "SourceMapParams");

  bind_fields<MapSourceEntry>(m, "MapSourceEntry")
      .def_readonly("origin", &MapSourceEntry::from);  // Python's name of the vantage point

  bind_fields<MapReflection>(m, "MapReflection");

  py::class_<SourceMap>(m, "SourceMap")
      .def(py::init<const SourceMapParams&, std::vector<std::string>>(),
           py::arg("params") = SourceMapParams{}, py::arg("models") = std::vector<std::string>{})
      .def(
          "update",
          [](SourceMap& self, double t, const Eigen::Ref<const Eigen::VectorXi>& stream,
             const Eigen::Ref<const Eigen::VectorXd>& x, const Eigen::Ref<const Eigen::VectorXd>& y,
             const Eigen::Ref<const Eigen::VectorXd>& bearing,
             const std::vector<std::string>& labels, const std::vector<int>& ended) {
            const Eigen::Index n = stream.size();
            if (x.size() != n || y.size() != n || bearing.size() != n ||
                labels.size() != static_cast<size_t>(n)) {
              throw std::invalid_argument("stream, x, y, bearing and labels need one length");
            }
            std::vector<SourceMapInput> in(static_cast<size_t>(n));
            for (Eigen::Index k = 0; k < n; ++k) {
              auto& q = in[static_cast<size_t>(k)];
              q.stream = stream[k];
              q.bearing.t = t;
              q.bearing.from = Eigen::Vector2d(x[k], y[k]);
              q.bearing.bearing = bearing[k];
              q.label = labels[static_cast<size_t>(k)];
            }
            self.update(t, in, ended);
          },
          py::arg("t"), py::arg("stream"), py::arg("x"), py::arg("y"), py::arg("bearing"),
          py::arg("labels"), py::arg("ended"),
          "One time step of accepted observations: stream ids, robot positions (m) and map-frame "
          "bearings (rad), labels; `ended`: streams that ended this step.")
      .def_property_readonly("sources", &SourceMap::sources)
      .def_property_readonly("reflections", &SourceMap::reflections)
      .def("set_walls", [](SourceMap& self, const Eigen::Ref<const Eigen::MatrixXd>& w) {
        self.set_walls(walls_from_rows(w));
      }, py::arg("walls"), kWallsDoc)
      .def("__len__", &SourceMap::size);

  bind_fields<SourceEstimate>(m, "SourceEstimate")
      .def_property_readonly("kind", [](const SourceEstimate& e) { return kind_name(e.kind); });

  py::class_<RansacTriangulator>(m, "RansacTriangulator")
      .def(py::init<const TriangulationParams&>(), py::arg("params") = TriangulationParams{})
      .def("estimate", &RansacTriangulator::estimate, py::arg("x"), py::arg("y"),
           py::arg("bearing"), py::arg("salt") = 0, py::arg("warm_start") = std::nullopt,
           "Table I for one stream: robot positions x, y (m) and global bearings (rad), oldest "
           "first")
      .def("cross_points", &RansacTriangulator::cross_points, py::arg("x"), py::arg("y"),
           py::arg("bearing"), "2 x K valid pair cross points");

  bind_fields<MappedSource>(m, "MappedSource");

  py::class_<SoundMap>(m, "SoundMap")
      .def(py::init<const TrackingParams&, const TriangulationParams&, const FusionParams&,
                    const LabelVoteParams&, const SourceMapParams&, std::vector<std::string>>(),
           py::arg("tracking") = TrackingParams{},
           py::arg("triangulation") = TriangulationParams{}, py::arg("fusion") = FusionParams{},
           py::arg("labels") = LabelVoteParams{}, py::arg("source_map") = SourceMapParams{},
           py::arg("models") = std::vector<std::string>{})
      .def(
          "update",
          [](SoundMap& self, double t, double x, double y, double theta,
             const Eigen::Ref<const Eigen::VectorXd>& azimuth,
             const std::vector<std::string>& labels,
             const Eigen::Ref<const Eigen::VectorXd>& power,
             const std::optional<Eigen::MatrixXf>& distances) {
            if (labels.size() != static_cast<size_t>(azimuth.size()) ||
                power.size() != azimuth.size()) {
              throw std::invalid_argument("azimuth, labels and power must have the same length");
            }
            if (distances && distances->size() > 0 && distances->rows() != azimuth.size()) {
              throw std::invalid_argument("distances must have one row per observation");
            }
            std::vector<Observation> obs(labels.size());
            for (size_t k = 0; k < obs.size(); ++k) {
              const auto i = static_cast<Eigen::Index>(k);
              obs[k].azimuth = azimuth[i];
              obs[k].label = labels[k];
              obs[k].power = power[i];
              if (distances && distances->size() > 0) {
                obs[k].distances.resize(static_cast<size_t>(distances->cols()));
                for (Eigen::Index c = 0; c < distances->cols(); ++c) {
                  obs[k].distances[static_cast<size_t>(c)] = (*distances)(i, c);
                }
              }
            }
            return self.update(t, Pose2D{x, y, theta}, obs);
          },
          py::arg("t"), py::arg("x"), py::arg("y"), py::arg("theta"), py::arg("azimuth"),
          py::arg("labels"), py::arg("power"), py::arg("distances") = std::nullopt,
          "One time step; azimuth in rad (robot frame); distances (n x models, nats) optional. "
          "Returns each observation's stream id.")
      .def(
          "run",
          [](SoundMap& self, const Eigen::Ref<const Eigen::VectorXd>& t,
             const Eigen::Ref<const Eigen::MatrixXd>& poses,
             const Eigen::Ref<const Eigen::VectorXi>& frame,
             const Eigen::Ref<const Eigen::VectorXd>& azimuth,
             const std::vector<std::string>& labels,
             const Eigen::Ref<const Eigen::VectorXd>& power) {
            const Eigen::Index n = azimuth.size();
            if (poses.rows() != t.size() || poses.cols() != 3) {
              throw std::invalid_argument("poses must be (len(t), 3)");
            }
            if (frame.size() != n || power.size() != n || labels.size() != static_cast<size_t>(n)) {
              throw std::invalid_argument("frame, azimuth, labels and power must have one length");
            }
            Eigen::VectorXi ids = Eigen::VectorXi::Constant(n, -1);
            Eigen::Index k = 0;
            std::vector<Observation> obs;
            for (Eigen::Index f = 0; f < t.size(); ++f) {
              if (k < n && frame[k] < f) throw std::invalid_argument("frame must be sorted");
              const Eigen::Index first = k;
              obs.clear();
              for (; k < n && frame[k] == f; ++k) {
                obs.push_back({azimuth[k], labels[static_cast<size_t>(k)], power[k], {}});
              }
              const std::vector<int> got =
                  self.update(t[f], Pose2D{poses(f, 0), poses(f, 1), poses(f, 2)}, obs);
              for (size_t m = 0; m < got.size(); ++m) {
                ids[first + static_cast<Eigen::Index>(m)] = got[m];
              }
            }
            if (k != n) throw std::invalid_argument("frame indices must be in [0, len(t))");
            return ids;
          },
          py::arg("t"), py::arg("poses"), py::arg("frame"), py::arg("azimuth"), py::arg("labels"),
          py::arg("power"),
          "All frames at once: t (F,), poses (F, 3), and per observation its frame index "
          "(sorted), azimuth (rad, robot frame), label and power. Returns the stream ids.")
      .def_property_readonly("sources", &SoundMap::sources)
      .def_property_readonly("history", &SoundMap::history)
      .def(
          "history_since",
          [](const SoundMap& self, size_t start) {
            const auto& h = self.history();
            return std::vector<MappedSource>(
                h.begin() + static_cast<std::ptrdiff_t>(std::min(start, h.size())), h.end());
          },
          py::arg("start"), "Ended sources from index `start` on (the history only grows)")
      .def_property_readonly("map_sources",
                             [](const SoundMap& self) { return self.source_map().sources(); })
      .def_property_readonly("map_reflections",
                             [](const SoundMap& self) { return self.source_map().reflections(); })
      .def("set_walls", [](SoundMap& self, const Eigen::Ref<const Eigen::MatrixXd>& w) {
        self.set_walls(walls_from_rows(w));
      }, py::arg("walls"), kWallsDoc)
      .def_property_readonly("walls", [](const SoundMap& self) {
        return walls_to_rows(self.source_map().walls());
      }, "the walls given (n, 6): ax, ay, bx, by, nx, ny")
      .def_property_readonly("time", &SoundMap::time)
      .def_property_readonly("merges", &SoundMap::merges)
      .def_property_readonly("live_streams",
                             [](const SoundMap& self) { return self.tracker().live().size(); });
}

}  // namespace soundmap::bindings
