// The PCMs model file (.pcms) in C++: the archive soundmap.pcms.PcmsModelSet.save writes (a
// numpy .npz: format, version, labels, codebooks, thresholds, spread_mean, spread_std and the
// settings JSON), read into the same PcmsModelSet the Python chain identifies with, so C++ runs
// over a model file give the outputs of `soundmap run` with it.
#pragma once

#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "soundmap/params.hpp"
#include "soundmap/pcms.hpp"

namespace soundmap {

/// A model file that is missing, not an .npz soundmap wrote, or of another format or version.
struct ModelFileError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// The models of a .pcms file with the binarizer and decision settings it was trained with
/// (sample_rate / frame_length are soundmap's 16000 Hz, 1024 samples, as soundmap.pcms sets).
PcmsModelSet load_pcms_models(const std::string& path);

/// Copy the keys of a JSON object into a params struct by its description (config keys; nested
/// structs and "-" fields are left alone, absent keys keep their values).
template <class P>
void params_from_json(P& params, const nlohmann::json& j) {
  P::describe([&](const ParamInfo& info, auto member) {
    using M = std::remove_reference_t<decltype(params.*member)>;
    const std::string key = *info.key ? info.key : info.member;
    if constexpr (!is_params<M>::value) {
      if (key != "-" && j.contains(key)) params.*member = j.at(key).template get<M>();
    }
  });
}

}  // namespace soundmap
