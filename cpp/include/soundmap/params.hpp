// One description per params struct: every field is declared once, in an X-macro list, with its
// type, name, default, config key, unit, allowed range and doc. SOUNDMAP_PARAMS expands the list
// into the members (`type name = default;`) and a static describe(visitor) that calls
// visitor(ParamInfo, &Struct::member) for each field in order. The Python binding, the config
// sections, their range checks and `soundmap config dump` are all generated from describe().
//
//   #define SOUNDMAP_MY_PARAMS(X)
//     X(double, gain, 1.0, "", "dB", 0.0, 60.0, "what it does")   (one X per field, each line
//     X(int, taps, 8, "", "", 1.0, kInf, "...")                    ending in a backslash)
//   struct MyParams { SOUNDMAP_PARAMS(MyParams, SOUNDMAP_MY_PARAMS) };
//
// Columns: C++ type, member, default, config key ("" = the member, "-" = none), unit, min,
// max, doc.
#pragma once

#include <limits>
#include <type_traits>

namespace soundmap {

/// Unbounded side of an allowed range.
inline constexpr double kInf = std::numeric_limits<double>::infinity();

/// One field of a params struct, as its describe() states it.
struct ParamInfo {
  const char* member;  ///< the C++ member
  /// The config key in its section: "" = the member's name; "-" = not a config key (the stage
  /// sets it). For a nested params struct: the prefix of its fields' keys ("" = none).
  const char* key;
  const char* type;  ///< the C++ type as written in the list
  const char* unit;  ///< "" = dimensionless
  double min, max;   ///< allowed range, inclusive (+-kInf: unbounded; ignored for non-numbers)
  const char* doc;
};

/// True for the structs SOUNDMAP_PARAMS describes (a field of such a type is a nested struct).
template <class T, class = void>
struct is_params : std::false_type {};
template <class T>
struct is_params<T, std::void_t<decltype(T::soundmap_params)>> : std::true_type {};

}  // namespace soundmap

#define SOUNDMAP_PARAM_MEMBER_(type, name, def, key, unit, lo, hi, doc) type name = def;
#define SOUNDMAP_PARAM_INFO_(type, name, def, key, unit, lo, hi, doc) \
  v(::soundmap::ParamInfo{#name, key, #type, unit, lo, hi, doc}, &Self_::name);

/// The members of Struct from LIST(X), and `template <class V> static void describe(V&& v)`.
#define SOUNDMAP_PARAMS(Struct, LIST)   \
  LIST(SOUNDMAP_PARAM_MEMBER_)          \
  static constexpr bool soundmap_params = true; \
  template <class Visitor>              \
  static void describe(Visitor&& v) {   \
    using Self_ = Struct;               \
    LIST(SOUNDMAP_PARAM_INFO_)          \
  }

// Result structs (plain data a stage returns) describe their fields the same way, with fewer
// columns: C++ type, member, default, doc. SOUNDMAP_FIELDS expands the list into the members and
// a static fields(visitor) calling visitor(member name, &Struct::member, doc) in order; the
// binding's read-only attributes are generated from it (bind_fields<T>). A type with a comma in
// it needs an alias first.
#define SOUNDMAP_FIELD_MEMBER_(type, name, def, doc) type name = def;
#define SOUNDMAP_FIELD_INFO_(type, name, def, doc) v(#name, &Self_::name, doc);

#define SOUNDMAP_FIELDS(Struct, LIST)   \
  LIST(SOUNDMAP_FIELD_MEMBER_)          \
  template <class Visitor>              \
  static void fields(Visitor&& v) {     \
    using Self_ = Struct;               \
    LIST(SOUNDMAP_FIELD_INFO_)          \
  }
