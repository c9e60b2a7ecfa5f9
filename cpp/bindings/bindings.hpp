// One registration function per stage group; module.cpp calls them in pipeline order.
#pragma once

#include <pybind11/pybind11.h>

namespace soundmap::bindings {
void bind_array(pybind11::module_& m);  // ArrayGeometry, Stft
void bind_pcms(pybind11::module_& m);   // PCMs identification
void bind_robot(pybind11::module_& m);  // OccupancyMap, ParticleFilterLocalizer, plan_trajectory
void bind_mapping(pybind11::module_& m);  // SoundStream tracking, RansacTriangulator, SoundMap
void bind_array(pybind11::module_& m);     // ArrayGeometry, Stft
void bind_frontend(pybind11::module_& m);  // Dsbf, MainLobeFitter, FBS, FrontEnd
}  // namespace soundmap::bindings
