// File I/O for the C++ examples: array JSON ({"name":..., "mics": [[x,y,z],...]}) and
// multichannel WAV/FLAC via libsndfile. The Python package has the same readers.
#pragma once

#include <Eigen/Core>
#include <string>

#include "soundmap/array.hpp"

namespace soundmap {

/// Reads {"name": str, "mics": [[x, y, z], ...]} (metres, robot frame). Throws with the reason.
ArrayGeometry load_array_json(const std::string& path);

struct Recording {
  int sample_rate = 0;
  Eigen::MatrixXf samples;  ///< channels × frames, float in [-1, 1]
};

/// Reads a WAV/FLAC file; refuses empty files and NaN/Inf samples.
Recording load_audio(const std::string& path);

}  // namespace soundmap
