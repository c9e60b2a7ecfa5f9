// One registration function per stage group; module.cpp (soundmap._core) calls them in
// pipeline order.
#pragma once

#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <Eigen/Core>
#include <cmath>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "soundmap/params.hpp"
#include "soundmap/source_map.hpp"

namespace soundmap::bindings {
void bind_array(pybind11::module_& m);     // ArrayGeometry, Stft
void bind_pcms(pybind11::module_& m);      // PCMs identification
void bind_robot_params(pybind11::module_& m);  // LaserConfig, LocalizationConfig, PlanningConfig
// soundmap._robot (module_robot.cpp):
void bind_robot(pybind11::module_& m);     // OccupancyMap, ParticleFilterLocalizer, plan_trajectory
void bind_mapping(pybind11::module_& m);   // SoundStream tracking, RansacTriangulator, SoundMap
void bind_frontend(pybind11::module_& m);  // Dsbf, MainLobeFitter, FBS, FrontEnd
void bind_chain(pybind11::module_& m);     // AuditionChain (after the stages it holds)

/// A result struct (SOUNDMAP_FIELDS) from its description: a read-only attribute per field
/// (doc = the field's doc). Field types must be bound (or convertible) already; an enum field
/// is left to the caller (bound as its name, a string).
template <class T>
pybind11::class_<T> bind_fields(pybind11::module_& m, const char* name) {
  pybind11::class_<T> cls(m, name);
  T::fields([&](const char* member, auto field, const char* doc) {
    using F = std::remove_reference_t<decltype(std::declval<const T&>().*field)>;
    if constexpr (!std::is_enum_v<F>) cls.def_readonly(member, field, doc);
  });
  return cls;
}

/// A params struct (SOUNDMAP_PARAMS) from its description: a default constructor, a read-write
/// attribute per field (doc = the field's doc) and the class attribute `schema`, a tuple of one
/// dict per field in declaration order: name (member), key (config key; None = not a config
/// key; for a nested struct the prefix of its keys), type (C++), nested (a params struct),
/// default, unit, doc, min, max (None = unbounded). Nested types must be bound first.
template <class T>
pybind11::class_<T> bind_params(pybind11::module_& m, const char* name) {
  namespace py = pybind11;
  py::class_<T> cls(m, name);
  cls.def(py::init<>());
  py::list schema;
  const T defaults{};
  T::describe([&](const ParamInfo& p, auto member) {
    using M = std::remove_reference_t<decltype(defaults.*member)>;
    cls.def_readwrite(p.member, member, p.doc);
    const std::string key(p.key);
    const bool nested = is_params<M>::value;
    const auto bound = [](double v) { return std::isfinite(v) ? py::object(py::float_(v)) : py::none(); };
    py::dict f;
    f["name"] = p.member;
    f["key"] = key == "-" ? py::object(py::none())
                          : py::object(py::str(key.empty() && !nested ? std::string(p.member) : key));
    f["type"] = p.type;
    f["nested"] = nested;
    f["default"] = py::cast(defaults.*member);
    f["unit"] = p.unit;
    f["doc"] = p.doc;
    f["min"] = bound(p.min);
    f["max"] = bound(p.max);
    schema.append(f);
  });
  cls.attr("schema") = py::tuple(schema);
  return cls;
}
/// Walls as rows (ax, ay, bx, by, nx, ny): segment a-b, normal n into the room.
inline std::vector<Wall> walls_from_rows(const Eigen::Ref<const Eigen::MatrixXd>& w) {
  if (w.size() > 0 && w.cols() != 6) {
    throw std::invalid_argument("walls must be (n, 6): ax, ay, bx, by, nx, ny");
  }
  std::vector<Wall> out(static_cast<size_t>(w.size() > 0 ? w.rows() : 0));
  for (size_t k = 0; k < out.size(); ++k) {
    const auto i = static_cast<Eigen::Index>(k);
    out[k].a = {w(i, 0), w(i, 1)};
    out[k].b = {w(i, 2), w(i, 3)};
    out[k].normal = {w(i, 4), w(i, 5)};
  }
  return out;
}
/// ... and back.
inline Eigen::MatrixXd walls_to_rows(const std::vector<Wall>& walls) {
  Eigen::MatrixXd out(static_cast<Eigen::Index>(walls.size()), 6);
  for (size_t k = 0; k < walls.size(); ++k) {
    const Wall& w = walls[k];
    out.row(static_cast<Eigen::Index>(k)) << w.a.x(), w.a.y(), w.b.x(), w.b.y(), w.normal.x(),
        w.normal.y();
  }
  return out;
}
inline constexpr const char* kWallsDoc =
    "the room's reflectors for the reflection test: (n, 6) rows ax, ay, bx, by, nx, ny "
    "(segment a-b, unit normal into the room); empty: no test";

}  // namespace soundmap::bindings
