// The array front-end of one frame (paper Fig. 1, III-A): STFT -> DSBF spatial spectrum ->
// MLF detections -> FBS separated spectra. Plain data out; the same code serves the Python
// API, the CLI and the C++ example.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

#include "soundmap/array.hpp"
#include "soundmap/background.hpp"
#include "soundmap/dsbf.hpp"
#include "soundmap/fbs.hpp"
#include "soundmap/mlf.hpp"
#include "soundmap/spatial_spectrum.hpp"
#include "soundmap/stft.hpp"
#include "soundmap/params.hpp"

namespace soundmap {

/// DSBF, the background tracker, MLF and FBS (paper III-A, V-B): config section [frontend]
/// holds the fields of all the nested structs under their own names.
#define SOUNDMAP_FRONTEND_PARAMS(X)                                                              \
  X(StftParams, stft, {}, "", "", -kInf, kInf, "frames")                                       \
  X(DsbfParams, dsbf, {}, "", "", -kInf, kInf, "spatial spectrum")                             \
  X(BackgroundParams, background, {}, "", "", -kInf, kInf, "background spatial spectrum")     \
  X(MlfParams, mlf, {}, "", "", -kInf, kInf, "main-lobe fitting")                              \
  X(std::string, spatial_spectrum, "dsbf", "", "", -kInf, kInf,                                \
    "the spatial spectrum MLF fits (spatial_spectrum.hpp; soundmap._core."                     \
    "spatial_spectrum_methods() lists them): \"dsbf\" (paper III-A) or \"srp-phat\" (steered "  \
    "response power with the phase transform); FBS separates from the DSBF-enhanced spectra "  \
    "whichever method localizes")                                                             \
  X(int, spectrum_frames, 1, "", "", 1.0, 64.0,                                                \
    "MLF fits the mean spatial spectrum of this many consecutive frames (this one and the "     \
    "previous ones of the stream): the direct sound's lobe stays while the reverberant "      \
    "field's fluctuations average out, as the snapshots of MUSIC's covariance do; 1 = each "   \
    "frame alone (the paper)")

struct FrontEndParams {
  SOUNDMAP_PARAMS(FrontEndParams, SOUNDMAP_FRONTEND_PARAMS)
};

#define SOUNDMAP_FRAME_RESULT_FIELDS(X)                                                        \
  X(double, t, 0.0, "frame centre (s)")                                                        \
  X(std::vector<Detection>, detections, {}, "strongest first")                                 \
  X(Eigen::MatrixXcf, separated, {}, "n_det x bins (FBS)")                                     \
  X(SpatialSpectrum, spectrum, {}, "the frame's spatial spectrum")                             \
  X(Eigen::VectorXf, background, {}, "bands: the tracked background level MLF tested against")

struct FrameResult {
  SOUNDMAP_FIELDS(FrameResult, SOUNDMAP_FRAME_RESULT_FIELDS)
};

/// State: the background tracker (BackgroundSpectrum) carries the background level from frame
/// to frame, so a FrontEnd serves one stream of consecutive frames; reset() starts another.
/// With background_time_constant 0 every frame stands alone.
class FrontEnd {
 public:
  FrontEnd(const ArrayGeometry& geometry, const FrontEndParams& params = {});

  /// One frame: mics x frame_length samples, the next of this stream; t is copied into the
  /// result.
  FrameResult process(const Eigen::Ref<const Eigen::MatrixXf>& frame, double t = 0.0);
  /// The same from channel-contiguous samples (the chain's frame buffer, C-order numpy).
  FrameResult process_rows(const Eigen::Ref<const RowMatrixXf>& frame, double t = 0.0);
  /// From spectra (mics x bins), for callers that already hold them.
  FrameResult process_spectra(const Spectra& x, double t = 0.0);
  /// Every full frame of a recording (mics x samples), as a new stream (reset() first): frame i
  /// covers samples [hop i, hop i + frame_length), t = (hop i + frame_length / 2) / sample_rate.
  std::vector<FrameResult> process_recording(const Eigen::Ref<const Eigen::MatrixXf>& samples);
  /// The array turned by this angle (rad, counter-clockwise) since the previous frame: the
  /// stored spectra of spectrum_frames > 1 are rotated with it, so that the mean is taken over
  /// world directions, not over the array's own (an unrotated mean trails the turn: +1.6 deg
  /// of bias at 25 deg/s with 4 frames on the demo). A no-op for spectrum_frames 1.
  void turned(double radians);
  /// Forget the background and spectrum history (the next frame starts a new stream).
  void reset() {
    background_.reset();
    history_.clear();
    next_ = 0;
  }

  const Stft& stft() const { return stft_; }
  const Dsbf& dsbf() const { return dsbf_; }
  const MainLobeFitter& mlf() const { return mlf_; }
  const BackgroundSpectrum& background() const { return background_; }
  const SpatialSpectrumMethod& spatial_spectrum() const { return *method_; }
  const FrontEndParams& params() const { return params_; }

 private:
  FrontEndParams params_;
  Stft stft_;
  Dsbf dsbf_;
  MainLobeFitter mlf_;
  BackgroundSpectrum background_;
  const SpatialSpectrumMethod* method_;
  std::vector<BandPower> history_;  ///< the previous spectrum_frames - 1 band powers (a ring)
  size_t next_ = 0;                 ///< the ring slot the next frame overwrites
  /// Replaces s by the mean over the frame and its stored predecessors, then stores the frame.
  void average_with_history(SpatialSpectrum& s);
};

}  // namespace soundmap
