#include "soundmap/pcms_io.hpp"

#include <zlib.h>

#include <cstdint>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>

namespace soundmap {

namespace {

constexpr const char* kFormat = "soundmap-pcms";  // soundmap.pcms.FORMAT
constexpr int kVersion = 1;                        // soundmap.pcms.VERSION

std::uint32_t le32(const std::string& b, size_t at) {
  if (at + 4 > b.size()) throw ModelFileError("truncated archive");
  std::uint32_t v = 0;
  for (int k = 3; k >= 0; --k) v = (v << 8) | static_cast<unsigned char>(b[at + static_cast<size_t>(k)]);
  return v;
}
std::uint16_t le16(const std::string& b, size_t at) {
  if (at + 2 > b.size()) throw ModelFileError("truncated archive");
  return static_cast<std::uint16_t>(static_cast<unsigned char>(b[at]) |
                                    (static_cast<unsigned char>(b[at + 1]) << 8));
}

/// The members of a zip archive (stored or deflated, as numpy's savez / savez_compressed write
/// them), by name.
std::map<std::string, std::string> read_zip(const std::string& z) {
  // End of central directory: the last signature 0x06054b50 (a comment may follow it).
  size_t eocd = std::string::npos;
  for (size_t i = z.size() < 22 ? 0 : z.size() - 22 + 1; i-- > 0;) {
    if (le32(z, i) == 0x06054b50) {
      eocd = i;
      break;
    }
  }
  if (eocd == std::string::npos) throw ModelFileError("not an .npz (zip) archive");
  const std::uint16_t entries = le16(z, eocd + 10);
  size_t at = le32(z, eocd + 16);
  std::map<std::string, std::string> out;
  for (int e = 0; e < entries; ++e) {
    if (le32(z, at) != 0x02014b50) throw ModelFileError("corrupt zip directory");
    const std::uint16_t method = le16(z, at + 10);
    const std::uint32_t packed = le32(z, at + 20), size = le32(z, at + 24);
    const std::uint16_t name_len = le16(z, at + 28), extra_len = le16(z, at + 30),
                        comment_len = le16(z, at + 32);
    const std::uint32_t local = le32(z, at + 42);
    if (packed == 0xFFFFFFFFu || size == 0xFFFFFFFFu || local == 0xFFFFFFFFu) {
      throw ModelFileError("zip64 members are not read here (a model file is small)");
    }
    const std::string name = z.substr(at + 46, name_len);
    at += 46u + name_len + extra_len + comment_len;
    if (le32(z, local) != 0x04034b50) throw ModelFileError("corrupt zip member " + name);
    const size_t data = local + 30u + le16(z, local + 26) + le16(z, local + 28);
    if (data + packed > z.size()) throw ModelFileError("truncated zip member " + name);
    std::string raw(size, '\0');
    if (method == 0) {
      raw = z.substr(data, packed);
    } else if (method == 8) {
      z_stream s{};
      if (inflateInit2(&s, -MAX_WBITS) != Z_OK) throw ModelFileError("zlib: inflateInit2");
      s.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(z.data() + data));
      s.avail_in = packed;
      s.next_out = reinterpret_cast<Bytef*>(raw.data());
      s.avail_out = size;
      const int rc = inflate(&s, Z_FINISH);
      inflateEnd(&s);
      if (rc != Z_STREAM_END || s.total_out != size) throw ModelFileError("corrupt member " + name);
    } else {
      throw ModelFileError("zip member " + name + " has compression method " + std::to_string(method));
    }
    out[name] = std::move(raw);
  }
  return out;
}

/// One .npy array: its dtype ("<f4", "<i8", "<U15", ...), shape and raw little-endian data.
struct Npy {
  std::string descr;
  std::vector<long> shape;
  std::string data;
  long count() const {
    long n = 1;
    for (const long d : shape) n *= d;
    return n;
  }
};

Npy parse_npy(const std::string& b, const std::string& name) {
  if (b.size() < 10 || b.compare(0, 6, "\x93NUMPY") != 0) throw ModelFileError(name + " is not a .npy array");
  const int major = static_cast<unsigned char>(b[6]);
  const size_t header_len = major == 1 ? le16(b, 8) : le32(b, 8);
  const size_t start = major == 1 ? 10 : 12;
  const std::string h = b.substr(start, header_len);
  Npy a;
  const auto quoted = [&](const char* key) {
    const size_t k = h.find(key);
    if (k == std::string::npos) throw ModelFileError(name + ": no " + key + " in the .npy header");
    const size_t q0 = h.find('\'', k + std::strlen(key));
    const size_t q1 = h.find('\'', q0 + 1);
    return h.substr(q0 + 1, q1 - q0 - 1);
  };
  a.descr = quoted("'descr':");
  if (h.find("'fortran_order': True") != std::string::npos) throw ModelFileError(name + " is Fortran-ordered");
  const size_t s0 = h.find('(', h.find("'shape':")), s1 = h.find(')', s0);
  std::stringstream dims(h.substr(s0 + 1, s1 - s0 - 1));
  for (std::string d; std::getline(dims, d, ',');) {
    if (d.find_first_not_of(" ") != std::string::npos) a.shape.push_back(std::stol(d));
  }
  a.data = b.substr(start + header_len);
  return a;
}

/// numpy's fixed-width unicode ("<Un": n UTF-32LE code units an element, NUL-padded) as UTF-8
/// (model labels and settings are ASCII, other code points are refused).
std::vector<std::string> unicode(const Npy& a, const std::string& name) {
  if (a.descr.size() < 3 || a.descr.compare(0, 2, "<U") != 0) throw ModelFileError(name + " is not text");
  const size_t width = std::stoul(a.descr.substr(2));
  std::vector<std::string> out;
  for (long i = 0; i < a.count(); ++i) {
    std::string s;
    for (size_t c = 0; c < width; ++c) {
      const std::uint32_t cp = le32(a.data, 4 * (static_cast<size_t>(i) * width + c));
      if (cp == 0) break;
      if (cp > 0x7F) throw ModelFileError(name + " holds non-ASCII text");
      s.push_back(static_cast<char>(cp));
    }
    out.push_back(s);
  }
  return out;
}

std::vector<float> floats(const Npy& a, const std::string& name) {
  if (a.descr != "<f4") throw ModelFileError(name + " is " + a.descr + ", not float32");
  std::vector<float> v(static_cast<size_t>(a.count()));
  if (a.data.size() < 4 * v.size()) throw ModelFileError(name + " is truncated");
  std::memcpy(v.data(), a.data.data(), 4 * v.size());  // x86 and ARM are little-endian
  return v;
}

}  // namespace

PcmsModelSet load_pcms_models(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw ModelFileError("PCMs model file " + path + " does not exist or cannot be read");
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::map<std::string, Npy> a;
  try {
    for (const auto& [name, data] : read_zip(bytes)) a[name] = parse_npy(data, name);
    for (const char* k : {"format.npy", "version.npy", "labels.npy", "codebooks.npy",
                          "thresholds.npy", "spread_mean.npy", "spread_std.npy", "settings.npy"}) {
      if (!a.count(k)) throw ModelFileError(std::string("no member ") + k);
    }
    if (unicode(a["format.npy"], "format").at(0) != kFormat) throw ModelFileError("another format");
    const Npy& ver = a["version.npy"];
    if (ver.descr != "<i8" || ver.data.size() < 8) throw ModelFileError("version is not an int64");
    std::int64_t version = 0;
    std::memcpy(&version, ver.data.data(), 8);
    if (version != kVersion) {
      throw ModelFileError("PCMs model format version " + std::to_string(version) + "; this reads " +
                           std::to_string(kVersion));
    }
    const nlohmann::json settings = nlohmann::json::parse(unicode(a["settings.npy"], "settings").at(0));
    BinarizerParams binarizer;
    params_from_json(binarizer, settings);
    DecisionParams decision;
    params_from_json(decision, settings);
    const std::vector<std::string> labels = unicode(a["labels.npy"], "labels");
    const Npy& books = a["codebooks.npy"];
    const std::vector<float> book = floats(books, "codebooks"), thr = floats(a["thresholds.npy"], "thresholds"),
                             mu = floats(a["spread_mean.npy"], "spread_mean"),
                             sd = floats(a["spread_std.npy"], "spread_std");
    const size_t m = labels.size();
    if (books.shape.size() != 3 || static_cast<size_t>(books.shape[0]) != m || thr.size() != m ||
        mu.size() != m || sd.size() != m) {
      throw ModelFileError("inconsistent shapes");
    }
    const long k = books.shape[1], d = books.shape[2];
    std::vector<PitchClusterMap> models(m);
    for (size_t i = 0; i < m; ++i) {
      PitchClusterMap& pm = models[i];
      pm.label = labels[i];
      pm.codebook.resize(k, d);
      for (long r = 0; r < k; ++r)
        for (long c = 0; c < d; ++c) pm.codebook(r, c) = book[(static_cast<size_t>(i) * k + r) * d + c];
      pm.threshold = thr[i];
      pm.spread_mean = mu[i];
      pm.spread_std = sd[i];
    }
    return PcmsModelSet(binarizer, std::move(models), decision);
  } catch (const ModelFileError& e) {
    throw ModelFileError(path + " is not a soundmap PCMs model file (" + e.what() + ")");
  } catch (const std::exception& e) {  // JSON, number parsing, the model set's own checks
    throw ModelFileError(path + " is not a valid soundmap PCMs model file (" + e.what() + ")");
  }
}

}  // namespace soundmap
