# C++ example executables. soundmap_example(NAME SMOKE_ARGS...) builds cpp/examples/NAME.cpp,
# installs it on the venv's PATH and registers a ctest smoke run with the given arguments.
function(soundmap_example name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE soundmap_core)
  target_compile_options(${name} PRIVATE ${SOUNDMAP_WARNINGS})
  if(DEFINED SKBUILD)
    install(TARGETS ${name} RUNTIME DESTINATION ${SKBUILD_SCRIPTS_DIR})
  endif()
  if(SOUNDMAP_BUILD_TESTS AND ARGN)
    add_test(NAME example.${name} COMMAND ${name} ${ARGN}
             WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
  endif()
endfunction()

set(SOUNDMAP_DATA ${PROJECT_SOURCE_DIR}/python/soundmap/data)
soundmap_example(robot_drive ${SOUNDMAP_DATA}/maps/paper_room.yaml ${CMAKE_BINARY_DIR}/robot_drive_smoke --seconds 20)
soundmap_example(stft_info ${SOUNDMAP_DATA}/arrays/soundmap32.json)
soundmap_example(localize_wav ${SOUNDMAP_DATA}/arrays/soundmap32.json --synthetic)
# The whole chain on files (DSBF/MLF/FBS -> PCMs -> streams -> triangulation); the smoke run uses
# its built-in synthetic scene and library and fails unless a position was estimated.
soundmap_example(map_recording --synthetic --array ${SOUNDMAP_DATA}/arrays/soundmap32.json --out ${CMAKE_BINARY_DIR}/map_recording_smoke)
