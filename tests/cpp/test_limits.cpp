// Stated limits (issue #12, bounded resources): a header or parameter that would size a huge
// allocation or loop is refused with a message before anything is allocated. The numbers are
// those of python/soundmap/limits.py (docs/robustness.md).
#include <gtest/gtest.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <stdexcept>
#include <string>

#include "soundmap/array_io.hpp"
#include "soundmap/dsbf.hpp"
#include "soundmap/occupancy_map.hpp"
#include "soundmap/triangulation.hpp"

using namespace soundmap;
namespace fs = std::filesystem;

namespace {
fs::path scratch(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("soundmap_limits_" + name);
  fs::create_directories(d);
  return d;
}

void write(const fs::path& p, const std::string& data) {
  std::ofstream f(p, std::ios::binary);
  f << data;
}

std::string load_error(const fs::path& yaml) {
  try {
    OccupancyMap::load_ros(yaml.string());
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}
}  // namespace

TEST(Limits, PgmHeaderClaimingAHugeImageIsRefusedBeforeAllocating) {
  const fs::path d = scratch("pgm");
  write(d / "huge.pgm", "P5\n100000 100000\n255\n" + std::string(4096, '\xfe'));
  write(d / "huge.yaml", "image: huge.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\n");
  const std::string e = load_error(d / "huge.yaml");
  EXPECT_NE(e.find("100000 x 100000"), std::string::npos) << e;
  EXPECT_NE(e.find("limit"), std::string::npos) << e;
  fs::remove_all(d);
}

TEST(Limits, MapResolutionOutsideTheLimitsIsRefused) {
  const fs::path d = scratch("res");
  write(d / "m.pgm", "P5\n4 4\n255\n" + std::string(16, '\xfe'));
  write(d / "m.yaml", "image: m.pgm\nresolution: 0.000001\norigin: [0.0, 0.0, 0.0]\n");
  EXPECT_NE(load_error(d / "m.yaml").find("outside the limits"), std::string::npos);
  fs::remove_all(d);
}

TEST(Limits, MessagesQuoteFileBytesAsPrintableText) {
  const fs::path d = scratch("bytes");
  write(d / "m.yaml", "image: m.pgm\nresolution: 0.1\xff\xfe\norigin: [0.0, 0.0, 0.0]\n");
  const std::string e = load_error(d / "m.yaml");
  ASSERT_FALSE(e.empty());
  for (const char c : e) EXPECT_TRUE(static_cast<unsigned char>(c) < 0x80) << e;
  fs::remove_all(d);
}

TEST(Limits, GridAndInflationSizes) {
  EXPECT_THROW(OccupancyMap(3000, 3000, 0.1, 0.0, 0.0, std::vector<std::int8_t>(9)),
               std::invalid_argument);
  const OccupancyMap m(10, 10, 0.1, 0.0, 0.0, std::vector<std::int8_t>(100, OccupancyMap::kFree));
  EXPECT_THROW(m.inflated(1e6), std::invalid_argument);
  EXPECT_THROW(m.inflated(std::numeric_limits<double>::quiet_NaN()), std::invalid_argument);
  EXPECT_NO_THROW(m.inflated(0.3));
}

TEST(Limits, AzimuthGridAndSubbands) {
  const ArrayGeometry g = load_array_json(SOUNDMAP_DATA_DIR "/arrays/soundmap32.json");
  for (const double step : {0.001, 1e-300, 0.0, -1.0, 1e300}) {
    DsbfParams p;
    p.azimuth_step_deg = step;
    EXPECT_THROW(Dsbf(g, p), std::invalid_argument) << step;
  }
  DsbfParams p;
  p.subbands = 1000000;
  EXPECT_THROW(Dsbf(g, p), std::invalid_argument);
}

TEST(Limits, TriangulationSizes) {
  TriangulationParams p;
  p.max_bearings = 1000000000;
  EXPECT_THROW(RansacTriangulator{p}, std::invalid_argument);
  p = TriangulationParams{};
  p.ransac_starts = 1000000000;
  EXPECT_THROW(RansacTriangulator{p}, std::invalid_argument);
}
