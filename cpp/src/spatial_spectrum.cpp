#include "soundmap/spatial_spectrum.hpp"

#include <cmath>

#include "soundmap/registry.hpp"

namespace soundmap {
namespace {

// The paper's DSBF (III-A): Dsbf::spectrum as it is.
class DsbfMethod final : public SpatialSpectrumMethod {
 public:
  const char* name() const override { return "dsbf"; }
  void compute(const Dsbf& grid, const Spectra& x, SpatialSpectrum& out) const override { grid.spectrum(x, out); }
};

// SRP-PHAT: every mic's bin divided by its magnitude, then the same steered sum. Bins of the
// DSBF band only are normalized (the others are not read); a silent bin stays zero.
class SrpPhatMethod final : public SpatialSpectrumMethod {
 public:
  const char* name() const override { return "srp-phat"; }
  void compute(const Dsbf& grid, const Spectra& x, SpatialSpectrum& out) const override {
    Spectra phat = x;
    const int k0 = grid.band_bins(0).first, k1 = grid.band_bins(grid.bands() - 1).second;
    auto band = phat.middleCols(k0, k1 - k0 + 1);
    const Eigen::ArrayXXf mag = band.array().abs().max(1e-20f);
    band.array() /= mag.cast<std::complex<float>>();
    grid.spectrum(phat, out);
  }
};

const DsbfMethod kDsbf;
const SrpPhatMethod kSrpPhat;
const SpatialSpectrumMethod* const kMethods[] = {&kDsbf, &kSrpPhat};

}  // namespace

const SpatialSpectrumMethod& spatial_spectrum_method(const std::string& name) {
  return find_by_name(kMethods, name, "spatial-spectrum method");
}

std::vector<std::string> spatial_spectrum_methods() { return names_of(kMethods); }

}  // namespace soundmap
