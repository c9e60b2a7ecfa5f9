#include "soundmap/array_io.hpp"

#include <sndfile.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <vector>

namespace soundmap {

ArrayGeometry load_array_json(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open array file " + path);
  nlohmann::json j;
  try {
    in >> j;
  } catch (const nlohmann::json::exception& e) {
    throw std::runtime_error(path + ": not valid JSON (" + e.what() + ")");
  }
  if (!j.contains("mics") || !j["mics"].is_array()) {
    throw std::runtime_error(path + ": needs a \"mics\" list of [x, y, z] positions in metres");
  }
  const auto& mics = j["mics"];
  Eigen::Matrix3Xd pos(3, static_cast<Eigen::Index>(mics.size()));
  for (size_t i = 0; i < mics.size(); ++i) {
    const auto& p = mics[i];
    if (!p.is_array() || p.size() != 3 || !p[0].is_number() || !p[1].is_number() ||
        !p[2].is_number()) {
      throw std::runtime_error(path + ": mics[" + std::to_string(i) + "] must be [x, y, z]");
    }
    for (int k = 0; k < 3; ++k) pos(k, static_cast<Eigen::Index>(i)) = p[k].get<double>();
  }
  const std::string name = j.value("name", std::string("unnamed"));
  try {
    return ArrayGeometry(name, pos);
  } catch (const std::invalid_argument& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
}

Recording load_audio(const std::string& path) {
  SF_INFO info{};
  SNDFILE* f = sf_open(path.c_str(), SFM_READ, &info);
  if (!f) throw std::runtime_error("cannot read audio " + path + ": " + sf_strerror(nullptr));
  if (info.frames <= 0) {
    sf_close(f);
    throw std::runtime_error(path + " holds no samples");
  }
  std::vector<float> buf(static_cast<size_t>(info.frames) * info.channels);
  const sf_count_t got = sf_readf_float(f, buf.data(), info.frames);
  sf_close(f);
  if (got != info.frames) {
    throw std::runtime_error(path + " is truncated: read " + std::to_string(got) + " of " +
                             std::to_string(info.frames) + " frames");
  }
  Recording r;
  r.sample_rate = info.samplerate;
  r.samples = Eigen::Map<const Eigen::MatrixXf>(buf.data(), info.channels, info.frames);
  if (!r.samples.allFinite()) throw std::runtime_error(path + " contains NaN or Inf samples");
  return r;
}

}  // namespace soundmap
