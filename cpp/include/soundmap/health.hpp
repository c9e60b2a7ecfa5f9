// Channel health's per-frame arithmetic (python/soundmap/health.py, issue #12): what the
// monitor needs from every hop, done where the samples are. The decisions (gates, states,
// events) stay in Python; this is plain data in and out.
#pragma once

#include <Eigen/Core>

namespace soundmap {

/// Mean square of each channel (row) of a hop, summed in double: the channel levels the
/// monitor averages over its window. Rows may be strided (a view of the frame's newest hop).
Eigen::VectorXd channel_power(
    const Eigen::Ref<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>,
                     0, Eigen::OuterStride<>>& hop);

}  // namespace soundmap
