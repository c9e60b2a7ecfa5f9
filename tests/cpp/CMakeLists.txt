# One GoogleTest executable per tests/cpp/test_*.cpp, one ctest entry each: a process linked to
# MRPT loads ~290 shared libraries, so per-case discovery would pay that start-up per case.
find_package(GTest REQUIRED)
file(GLOB SOUNDMAP_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
foreach(src ${SOUNDMAP_TESTS})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE soundmap_core GTest::gtest GTest::gtest_main)
  target_compile_options(${name} PRIVATE ${SOUNDMAP_WARNINGS})
  target_compile_definitions(${name} PRIVATE
    SOUNDMAP_DATA_DIR="${PROJECT_SOURCE_DIR}/python/soundmap/data")
  add_test(NAME cpp.${name} COMMAND ${name})
endforeach()
