// The multi-channel real FFT scratch that Stft and DelayCross (health.cpp) share: a
// channel-contiguous input, one r2c plan over all channels (FFTW_ESTIMATE), made and destroyed
// under the planner mutex (FFTW's planner is not thread-safe). Internal to the library.
#pragma once

#include <fftw3.h>

#include <mutex>
#include <new>
#include <stdexcept>
#include <string>

#include "soundmap/stft.hpp"  // fftw_planner_mutex

namespace soundmap {

struct MultiChannelRfft {
  int n = 0, channels = 0;
  float* in = nullptr;           // channels x n, channel-contiguous
  fftwf_complex* out = nullptr;  // channels x (n/2+1)
  fftwf_plan fwd = nullptr;
  std::mutex exec;  // the scratch buffers are shared by calls on one owner

  MultiChannelRfft(int n_, int ch) : n(n_), channels(ch) {
    const int nb = n / 2 + 1;
    std::lock_guard<std::mutex> lock(fftw_planner_mutex());
    in = fftwf_alloc_real(static_cast<size_t>(n) * ch);
    out = fftwf_alloc_complex(static_cast<size_t>(nb) * ch);
    if (!in || !out) throw std::bad_alloc();
    fwd = fftwf_plan_many_dft_r2c(1, &n, ch, in, nullptr, 1, n, out, nullptr, 1, nb,
                                  FFTW_ESTIMATE);
    if (!fwd) throw std::runtime_error("FFTW could not plan a size-" + std::to_string(n) +
                                       " transform");
  }
  ~MultiChannelRfft() {
    std::lock_guard<std::mutex> lock(fftw_planner_mutex());
    if (fwd) fftwf_destroy_plan(fwd);
    fftwf_free(in);
    fftwf_free(out);
  }
  MultiChannelRfft(const MultiChannelRfft&) = delete;
  MultiChannelRfft& operator=(const MultiChannelRfft&) = delete;
};

}  // namespace soundmap
