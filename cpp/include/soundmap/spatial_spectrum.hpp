// The spatial-spectrum seam (paper Fig. 1, III-A): a method turns one frame's spectra into power
// over azimuth per sub-band, on the DSBF's direction grid and sub-bands, so that MLF's main-lobe
// model (built from the array's DSBF response to a point source) fits its peaks. Methods are
// stateless and chosen by name, as pyroomacoustics' doa.algorithms or OMPL's planner allocators:
//   "dsbf"      delay-and-sum beamforming with per-bin whitening (the paper's, the default);
//   "srp-phat"  steered response power with the phase transform (DiBiase 2000): DSBF of the
//               spectra normalized to unit magnitude per mic and bin, i.e. the sum over mic
//               pairs of PHAT-weighted cross-spectra at the steered delays (plus a constant).
// A point source's spectra have unit magnitude already, so both share MLF's main-lobe model.
// To add a method: derive from SpatialSpectrumMethod, add it to the table in
// spatial_spectrum.cpp; tests/cpp/test_spatial_spectrum.cpp runs every registered method through
// the same contract.
#pragma once

#include <string>
#include <vector>

#include "soundmap/dsbf.hpp"

namespace soundmap {

class SpatialSpectrumMethod {
 public:
  virtual ~SpatialSpectrumMethod() = default;
  /// The registry name (a config value: frontend.spatial_spectrum).
  virtual const char* name() const = 0;
  /// Power over grid.azimuths_deg() per sub-band of grid (reuses out's storage). Scale: a lone
  /// point source with a flat spectrum peaks at 1.
  virtual void compute(const Dsbf& grid, const Spectra& x, SpatialSpectrum& out) const = 0;
};

/// The registered method of this name; std::invalid_argument naming the known ones otherwise.
const SpatialSpectrumMethod& spatial_spectrum_method(const std::string& name);
/// Names of every registered method, the default ("dsbf") first.
std::vector<std::string> spatial_spectrum_methods();

}  // namespace soundmap
