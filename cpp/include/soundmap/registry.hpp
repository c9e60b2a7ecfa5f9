// The name tables behind the seams (spatial_spectrum.hpp, planning.hpp): a fixed array of
// stateless implementations, looked up by their name(); no mutable global registry.
#pragma once

#include <cstddef>
#include <stdexcept>
#include <string>
#include <vector>

namespace soundmap {

/// The entry of `table` whose name() is `name`; std::invalid_argument "unknown <what> '<name>'
/// (known: a, b)" otherwise.
template <class T, std::size_t N>
const T& find_by_name(const T* const (&table)[N], const std::string& name, const char* what) {
  for (const T* t : table)
    if (name == t->name()) return *t;
  std::string known;
  for (const T* t : table) known += (known.empty() ? "" : ", ") + std::string(t->name());
  throw std::invalid_argument("unknown " + std::string(what) + " '" + name + "' (known: " + known + ")");
}

/// The names of `table`'s entries, in order.
template <class T, std::size_t N>
std::vector<std::string> names_of(const T* const (&table)[N]) {
  std::vector<std::string> out;
  for (const T* t : table) out.emplace_back(t->name());
  return out;
}

}  // namespace soundmap
