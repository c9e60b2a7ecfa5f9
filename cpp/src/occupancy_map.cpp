#include "soundmap/occupancy_map.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <stdexcept>

namespace soundmap {
namespace {

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\"'");
  if (b == std::string::npos) return {};
  const auto e = s.find_last_not_of(" \t\r\"'");
  return s.substr(b, e - b + 1);
}

// File content quoted in a message: printable ASCII only (the message must be valid UTF-8 text
// for the Python binding; a damaged file holds any bytes), at most 40 characters.
std::string printable(const std::string& v, std::size_t max_chars = 40) {
  std::string out;
  for (const char ch : v.substr(0, max_chars)) {
    const auto c = static_cast<unsigned char>(ch);
    out.push_back(c >= 0x20 && c < 0x7f ? ch : '?');
  }
  return v.size() > max_chars ? out + "..." : out;
}

double to_number(const std::string& file, const std::string& key, const std::string& v) {
  try {
    std::size_t used = 0;
    const double d = std::stod(v, &used);
    if (used != v.size() || !std::isfinite(d)) throw std::invalid_argument(v);
    return d;
  } catch (const std::exception&) {
    throw std::runtime_error(file + ": '" + key + "' must be a number, got '" + printable(v) + "'");
  }
}

// PGM tokens may be separated by whitespace and '#' comments (netpbm spec).
std::string pgm_token(std::istream& in) {
  std::string tok;
  int c;
  while ((c = in.get()) != EOF) {
    if (c == '#') {
      while ((c = in.get()) != EOF && c != '\n') {}
    } else if (!std::isspace(c)) {
      tok.push_back(static_cast<char>(c));
      break;
    }
  }
  while ((c = in.peek()) != EOF && !std::isspace(c) && c != '#') tok.push_back(static_cast<char>(in.get()));
  return tok;
}

}  // namespace

OccupancyMap::OccupancyMap(int width, int height, double resolution, double origin_x,
                           double origin_y, std::vector<std::int8_t> cells)
    : width_(width), height_(height), resolution_(resolution), origin_x_(origin_x),
      origin_y_(origin_y), cells_(std::move(cells)) {
  if (width <= 0 || height <= 0) throw std::invalid_argument("OccupancyMap: empty grid");
  if (static_cast<long long>(width) * height > kMaxCells)
    throw std::invalid_argument("OccupancyMap: " + std::to_string(width) + " x " +
                                std::to_string(height) + " cells is more than the limit of " +
                                std::to_string(kMaxCells));
  if (!(resolution > 0.0) || !std::isfinite(resolution))
    throw std::invalid_argument("OccupancyMap: resolution must be a positive number of metres");
  if (!std::isfinite(origin_x) || !std::isfinite(origin_y))
    throw std::invalid_argument("OccupancyMap: origin must be finite");
  if (cells_.size() != static_cast<std::size_t>(width) * height)
    throw std::invalid_argument("OccupancyMap: cell count != width * height");
}

OccupancyMap OccupancyMap::from_matrix(
    const Eigen::Matrix<std::int8_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>& cells,
    double resolution, double origin_x, double origin_y) {
  std::vector<std::int8_t> v(cells.data(), cells.data() + cells.size());
  return OccupancyMap(static_cast<int>(cells.cols()), static_cast<int>(cells.rows()), resolution,
                      origin_x, origin_y, std::move(v));
}

int OccupancyMap::cell_x(double x) const {
  return static_cast<int>(std::floor((x - origin_x_) / resolution_));
}
int OccupancyMap::cell_y(double y) const {
  return static_cast<int>(std::floor((y - origin_y_) / resolution_));
}

OccupancyMap OccupancyMap::inflated(double radius) const {
  if (!std::isfinite(radius) || radius < 0.0)
    throw std::invalid_argument("OccupancyMap::inflated: radius must be a finite number >= 0 m");
  if (radius / resolution_ > kMaxInflationCells)
    throw std::invalid_argument("OccupancyMap::inflated: a " + std::to_string(radius) +
                                "-m disc is more than " + std::to_string(kMaxInflationCells) +
                                " cells of " + std::to_string(resolution_) + " m wide (the limit)");
  const int r = static_cast<int>(std::ceil(radius / resolution_ - 1e-9));
  std::vector<std::int8_t> out(cells_.size(), kFree);
  // Disc of cell offsets whose centres lie within radius (plus half a cell: the obstacle cell's
  // nearest point, not its centre, must be at least `radius` away).
  std::vector<std::pair<int, int>> disc;
  for (int dy = -r; dy <= r; ++dy)
    for (int dx = -r; dx <= r; ++dx) {
      const double gx = std::max(0.0, std::abs(dx) - 0.5) * resolution_;
      const double gy = std::max(0.0, std::abs(dy) - 0.5) * resolution_;
      if (gx * gx + gy * gy < radius * radius) disc.emplace_back(dx, dy);
    }
  for (int iy = 0; iy < height_; ++iy)
    for (int ix = 0; ix < width_; ++ix) {
      if (at(ix, iy) == kFree) continue;
      for (const auto& [dx, dy] : disc) {
        const int jx = ix + dx, jy = iy + dy;
        if (inside(jx, jy)) out[static_cast<std::size_t>(jy) * width_ + jx] = kOccupied;
      }
    }
  // Cells within radius of the grid border are not free either (outside is occupied).
  for (int iy = 0; iy < height_; ++iy)
    for (int ix = 0; ix < width_; ++ix)
      if (ix < r || iy < r || ix >= width_ - r || iy >= height_ - r)
        out[static_cast<std::size_t>(iy) * width_ + ix] = kOccupied;
  return OccupancyMap(width_, height_, resolution_, origin_x_, origin_y_, std::move(out));
}

OccupancyMap OccupancyMap::load_ros(const std::string& yaml_path) {
  namespace fs = std::filesystem;
  std::ifstream yf(yaml_path);
  if (!yf) throw std::runtime_error("map file " + yaml_path + " does not exist or is unreadable");
  std::map<std::string, std::string> kv;
  std::string line;
  int lineno = 0;
  while (std::getline(yf, line)) {
    ++lineno;
    const auto hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    if (trim(line).empty()) continue;
    const auto colon = line.find(':');
    if (colon == std::string::npos)
      throw std::runtime_error(yaml_path + ":" + std::to_string(lineno) +
                               ": expected 'key: value' (ROS map_server YAML)");
    kv[trim(line.substr(0, colon))] = trim(line.substr(colon + 1));
  }
  for (const char* key : {"image", "resolution", "origin"})
    if (!kv.count(key))
      throw std::runtime_error(yaml_path + ": missing key '" + key +
                               "' (map_server YAML needs image, resolution, origin)");
  const double res = to_number(yaml_path, "resolution", kv["resolution"]);
  if (!(res > 0)) throw std::runtime_error(yaml_path + ": resolution must be > 0 m/px");
  if (res < kMinResolution || res > kMaxResolution)
    throw std::runtime_error(yaml_path + ": resolution " + printable(kv["resolution"]) +
                             " m/px is outside the limits " + std::to_string(kMinResolution) +
                             ".." + std::to_string(kMaxResolution) + " m");
  std::string o = kv["origin"];
  if (o.size() < 2 || o.front() != '[' || o.back() != ']')
    throw std::runtime_error(yaml_path + ": origin must be a list [x, y, yaw]");
  std::vector<double> origin;
  std::stringstream os(o.substr(1, o.size() - 2));
  for (std::string item; std::getline(os, item, ',');)
    origin.push_back(to_number(yaml_path, "origin", trim(item)));
  if (origin.size() != 3) throw std::runtime_error(yaml_path + ": origin must be [x, y, yaw]");
  if (std::abs(origin[2]) > 1e-9)
    throw std::runtime_error(yaml_path + ": rotated maps (origin yaw != 0) are not supported");
  const bool negate = kv.count("negate") && to_number(yaml_path, "negate", kv["negate"]) != 0;
  const double occ_t =
      kv.count("occupied_thresh") ? to_number(yaml_path, "occupied_thresh", kv["occupied_thresh"]) : 0.65;
  const double free_t =
      kv.count("free_thresh") ? to_number(yaml_path, "free_thresh", kv["free_thresh"]) : 0.196;
  if (!(free_t >= 0 && free_t < occ_t && occ_t <= 1))
    throw std::runtime_error(yaml_path + ": need 0 <= free_thresh < occupied_thresh <= 1");

  fs::path img = kv["image"];
  if (img.is_relative()) img = fs::path(yaml_path).parent_path() / img;
  const std::string img_name = printable(img.string(), 400);  // the YAML's bytes, made printable
  std::ifstream pf(img, std::ios::binary);
  if (!pf) throw std::runtime_error(yaml_path + ": image " + img_name + " does not exist");
  const std::string magic = pgm_token(pf);
  if (magic != "P5" && magic != "P2")
    throw std::runtime_error(img_name +
                             ": the C++ loader reads PGM (P5/P2) images only; convert it or load "
                             "it from Python (which also reads PNG)");
  int w = 0, h = 0, maxval = 0;
  try {
    w = std::stoi(pgm_token(pf));
    h = std::stoi(pgm_token(pf));
    maxval = std::stoi(pgm_token(pf));
  } catch (const std::exception&) {
    throw std::runtime_error(img_name + ": malformed PGM header");
  }
  if (w <= 0 || h <= 0 || maxval <= 0 || maxval > 255)
    throw std::runtime_error(img_name + ": PGM must be 8-bit with a positive size");
  // The header's size, checked before the pixels are allocated (a damaged or hostile header
  // could claim 100000 x 100000).
  if (static_cast<long long>(w) * h > kMaxCells)
    throw std::runtime_error(img_name + ": a " + std::to_string(w) + " x " +
                             std::to_string(h) + "-pixel map is more than the limit of " +
                             std::to_string(kMaxCells) + " cells; crop it or use coarser cells");
  std::vector<int> pix(static_cast<std::size_t>(w) * h);
  if (magic == "P5") {
    pf.get();  // the single whitespace after maxval
    std::vector<unsigned char> raw(pix.size());
    pf.read(reinterpret_cast<char*>(raw.data()), static_cast<std::streamsize>(raw.size()));
    if (pf.gcount() != static_cast<std::streamsize>(raw.size()))
      throw std::runtime_error(img_name + ": truncated PGM data");
    std::copy(raw.begin(), raw.end(), pix.begin());
  } else {
    for (auto& p : pix) {
      const std::string t = pgm_token(pf);
      if (t.empty()) throw std::runtime_error(img_name + ": truncated PGM data");
      try {
        p = std::stoi(t);
      } catch (const std::exception&) {
        throw std::runtime_error(img_name + ": PGM pixel '" + printable(t) + "' is not a number");
      }
      if (p < 0 || p > maxval)
        throw std::runtime_error(img_name + ": PGM pixel " + printable(t) + " is outside 0.." +
                                 std::to_string(maxval));
    }
  }
  std::vector<std::int8_t> cells(pix.size());
  for (int r = 0; r < h; ++r)
    for (int c = 0; c < w; ++c) {
      const double v = static_cast<double>(pix[static_cast<std::size_t>(r) * w + c]) / maxval;
      const double p = negate ? v : 1.0 - v;  // occupancy probability (map_server trinary mode)
      const std::int8_t val = p > occ_t ? kOccupied : (p < free_t ? kFree : kUnknown);
      cells[static_cast<std::size_t>(h - 1 - r) * w + c] = val;  // image top row = highest y
    }
  return OccupancyMap(w, h, res, origin[0], origin[1], std::move(cells));
}

void OccupancyMap::save_ros(const std::string& yaml_path) const {
  namespace fs = std::filesystem;
  const fs::path yp(yaml_path);
  const fs::path img = fs::path(yp).replace_extension(".pgm");
  std::ofstream pf(img, std::ios::binary);
  if (!pf) throw std::runtime_error("cannot write " + img.string());
  pf << "P5\n" << width_ << " " << height_ << "\n255\n";
  for (int r = height_ - 1; r >= 0; --r)
    for (int c = 0; c < width_; ++c) {
      const std::int8_t v = at(c, r);
      pf.put(static_cast<char>(v == kFree ? 254 : (v == kOccupied ? 0 : 205)));
    }
  std::ofstream yf(yaml_path);
  if (!yf) throw std::runtime_error("cannot write " + yaml_path);
  yf << "image: " << img.filename().string() << "\nresolution: " << resolution_ << "\norigin: ["
     << origin_x_ << ", " << origin_y_ << ", 0.0]\nnegate: 0\noccupied_thresh: 0.65\n"
     << "free_thresh: 0.196\n";
}

}  // namespace soundmap
