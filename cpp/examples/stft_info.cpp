// Prints an array file's geometry and the analysis grid the pipeline will use (paper V-B).
// Usage: stft_info ARRAY.json
#include <cstdio>
#include <exception>

#include "soundmap/array.hpp"
#include "soundmap/array_io.hpp"
#include "soundmap/stft.hpp"

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s ARRAY.json\n", argv[0]);
    return 2;
  }
  try {
    const soundmap::ArrayGeometry g = soundmap::load_array_json(argv[1]);
    const soundmap::Stft stft(g.size());
    std::printf("array %s: %d mics, aperture %.3f m, horizontal radius %.3f m\n", g.name().c_str(),
                g.size(), g.aperture(), g.horizontal_radius());
    std::printf("frames of %d samples at %d Hz, hop %d, %d bins of %.3f Hz\n",
                stft.params().frame_length, stft.params().sample_rate, stft.params().hop_length,
                stft.bins(), stft.bin_frequency(1));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
  return 0;
}
