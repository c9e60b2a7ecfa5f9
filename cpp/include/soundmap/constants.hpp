// Angles shared by the stages, defined once (M_PI is POSIX, not standard C++).
#pragma once

namespace soundmap {

inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kTwoPi = 2.0 * kPi;
inline constexpr double kDeg = kPi / 180.0;  ///< radians per degree

}  // namespace soundmap
