cmake_minimum_required(VERSION 3.20)
project(soundmap VERSION 0.1.0 LANGUAGES CXX)

# Debian ships Boost's own config files; FindBoost is gone in CMake 4.
if(POLICY CMP0167)
  cmake_policy(SET CMP0167 NEW)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

# SKBUILD is "2" under scikit-build-core, so test DEFINED, never its truth value.
if(DEFINED SKBUILD)
  set(_default_tests OFF)
else()
  set(_default_tests ON)
endif()
option(SOUNDMAP_BUILD_TESTS "Build the GoogleTest unit tests and example smoke tests" ${_default_tests})
option(SOUNDMAP_BUILD_EXAMPLES "Build the C++ example executables" ON)
option(SOUNDMAP_BUILD_PYTHON "Build the pybind11 module" ON)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(PkgConfig REQUIRED)
pkg_check_modules(FFTW3F REQUIRED IMPORTED_TARGET fftw3f)
pkg_check_modules(SNDFILE REQUIRED IMPORTED_TARGET sndfile)
find_package(nlohmann_json 3 REQUIRED)
find_package(ZLIB REQUIRED)  # the .pcms model files are numpy .npz (deflated zip) archives
find_package(mrpt-slam REQUIRED)
find_package(mrpt-maps REQUIRED)
find_package(mrpt-obs REQUIRED)
find_package(mrpt-poses REQUIRED)
find_package(mrpt-bayes REQUIRED)
find_package(ompl 1.5 REQUIRED)
find_package(Boost REQUIRED CONFIG)
# OMPL_LIBRARIES also names Boost .so files Debian does not ship by default: link libompl alone.
find_library(OMPL_CORE_LIBRARY NAMES ompl HINTS ${OMPL_LIBRARY_DIRS} REQUIRED)

set(SOUNDMAP_WARNINGS -Wall -Wextra -Wpedantic)

# One translation unit per pipeline stage (array, stft, dsbf, mlf, fbs, pcms, tracking,
# triangulation, localization, planning), in two static libraries: the audition chain
# (Eigen + FFTW + libsndfile + zlib) and the robot (occupancy map, MRPT particle filter,
# A*/OMPL planning), so that a run with poses given never maps MRPT or OMPL (issue #14).
set(SOUNDMAP_ROBOT_SOURCES
  ${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/localization.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/occupancy_map.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/planning.cpp)
file(GLOB SOUNDMAP_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/*.cpp)
list(REMOVE_ITEM SOUNDMAP_SOURCES ${SOUNDMAP_ROBOT_SOURCES})

add_library(soundmap_audition STATIC ${SOUNDMAP_SOURCES})
target_include_directories(soundmap_audition PUBLIC
  ${CMAKE_CURRENT_SOURCE_DIR}/cpp/include)
target_link_libraries(soundmap_audition PUBLIC
  Eigen3::Eigen PkgConfig::FFTW3F nlohmann_json::nlohmann_json
  PkgConfig::SNDFILE ZLIB::ZLIB)
target_compile_options(soundmap_audition PRIVATE ${SOUNDMAP_WARNINGS})

add_library(soundmap_robot STATIC ${SOUNDMAP_ROBOT_SOURCES})
target_include_directories(soundmap_robot SYSTEM PUBLIC ${OMPL_INCLUDE_DIRS})
target_link_libraries(soundmap_robot PUBLIC
  soundmap_audition
  mrpt::slam mrpt::maps mrpt::obs mrpt::poses mrpt::bayes
  Boost::headers ${OMPL_CORE_LIBRARY})
target_compile_options(soundmap_robot PRIVATE ${SOUNDMAP_WARNINGS})

# Everything, for the C++ examples and unit tests.
add_library(soundmap_core INTERFACE)
target_link_libraries(soundmap_core INTERFACE soundmap_audition soundmap_robot)

if(SOUNDMAP_BUILD_PYTHON)
  find_package(Python REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
  # Two extension modules: soundmap._core (the audition chain, and the robot's params structs,
  # which the config schema needs; header-only) and soundmap._robot (occupancy map,
  # localization, planning), which imports _core for those structs.
  set(SOUNDMAP_ROBOT_BINDINGS
    ${CMAKE_CURRENT_SOURCE_DIR}/cpp/bindings/bind_robot.cpp
    ${CMAKE_CURRENT_SOURCE_DIR}/cpp/bindings/module_robot.cpp)
  file(GLOB SOUNDMAP_BINDINGS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cpp/bindings/*.cpp)
  list(REMOVE_ITEM SOUNDMAP_BINDINGS ${SOUNDMAP_ROBOT_BINDINGS})
  pybind11_add_module(_core ${SOUNDMAP_BINDINGS})
  target_link_libraries(_core PRIVATE soundmap_audition)
  pybind11_add_module(_robot ${SOUNDMAP_ROBOT_BINDINGS})
  target_link_libraries(_robot PRIVATE soundmap_robot)
  foreach(_module _core _robot)
    target_compile_options(${_module} PRIVATE ${SOUNDMAP_WARNINGS})
    if(DEFINED SKBUILD)
      install(TARGETS ${_module} LIBRARY DESTINATION soundmap)
    else()
      # Developer build: drop the modules next to the Python sources so PYTHONPATH=python works.
      set_target_properties(${_module} PROPERTIES
        LIBRARY_OUTPUT_DIRECTORY ${CMAKE_CURRENT_SOURCE_DIR}/python/soundmap)
    endif()
  endforeach()
endif()

# enable_testing() must come before the examples register their smoke runs.
if(SOUNDMAP_BUILD_TESTS)
  enable_testing()
endif()

if(SOUNDMAP_BUILD_EXAMPLES)
  add_subdirectory(cpp/examples)
endif()

if(SOUNDMAP_BUILD_TESTS)
  add_subdirectory(tests/cpp)
endif()
