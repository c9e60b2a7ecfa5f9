// The array front-end of one frame (paper Fig. 1, III-A): STFT -> DSBF spatial spectrum ->
// MLF detections -> FBS separated spectra. Plain data out; the same code serves the Python
// API, the CLI and the C++ example.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "soundmap/array.hpp"
#include "soundmap/dsbf.hpp"
#include "soundmap/fbs.hpp"
#include "soundmap/mlf.hpp"
#include "soundmap/spatial_spectrum.hpp"
#include "soundmap/stft.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// DSBF, MLF and FBS (paper III-A, V-B): config section [frontend] holds the fields of all
/// three nested structs under their own names.
#define SOUNDMAP_FRONTEND_PARAMS(X)                                                              \
  X(StftParams, stft, {}, "", "", -kInf, kInf, "frames")                                       \
  X(DsbfParams, dsbf, {}, "", "", -kInf, kInf, "spatial spectrum")                             \
  X(MlfParams, mlf, {}, "", "", -kInf, kInf, "main-lobe fitting")                              \
  X(std::string, spatial_spectrum, "dsbf", "", "", -kInf, kInf,                                \
    "the spatial spectrum MLF fits (spatial_spectrum.hpp; soundmap._core."                     \
    "spatial_spectrum_methods() lists them): \"dsbf\" (paper III-A) or \"srp-phat\" (steered "  \
    "response power with the phase transform); FBS separates from the DSBF-enhanced spectra "  \
    "whichever method localizes")

struct FrontEndParams {
  SOUNDMAP_PARAMS(FrontEndParams, SOUNDMAP_FRONTEND_PARAMS)
};

#define SOUNDMAP_FRAME_RESULT_FIELDS(X)                                                        \
  X(double, t, 0.0, "frame centre (s)")                                                        \
  X(std::vector<Detection>, detections, {}, "strongest first")                                 \
  X(Eigen::MatrixXcf, separated, {}, "n_det x bins (FBS)")                                     \
  X(SpatialSpectrum, spectrum, {}, "the frame's spatial spectrum")

struct FrameResult {
  SOUNDMAP_FIELDS(FrameResult, SOUNDMAP_FRAME_RESULT_FIELDS)
};

class FrontEnd {
 public:
  FrontEnd(const ArrayGeometry& geometry, const FrontEndParams& params = {});

  /// One frame: mics x frame_length samples; t is copied into the result.
  FrameResult process(const Eigen::Ref<const Eigen::MatrixXf>& frame, double t = 0.0) const;
  /// The same from channel-contiguous samples (the chain's frame buffer, C-order numpy).
  FrameResult process_rows(const Eigen::Ref<const RowMatrixXf>& frame, double t = 0.0) const;
  /// From spectra (mics x bins), for callers that already hold them.
  FrameResult process_spectra(const Spectra& x, double t = 0.0) const;
  /// Every full frame of a recording (mics x samples): frame i covers samples
  /// [hop i, hop i + frame_length), t = (hop i + frame_length / 2) / sample_rate.
  std::vector<FrameResult> process_recording(const Eigen::Ref<const Eigen::MatrixXf>& samples) const;

  const Stft& stft() const { return stft_; }
  const Dsbf& dsbf() const { return dsbf_; }
  const MainLobeFitter& mlf() const { return mlf_; }
  const SpatialSpectrumMethod& spatial_spectrum() const { return *method_; }
  const FrontEndParams& params() const { return params_; }

 private:
  FrontEndParams params_;
  Stft stft_;
  Dsbf dsbf_;
  MainLobeFitter mlf_;
  const SpatialSpectrumMethod* method_;
};

}  // namespace soundmap
