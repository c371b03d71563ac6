// taps.py's interpolation rules in C++, shared by the kernels that build taps (tables.cpp, gather.cpp) and the
// depth-guided way back (depth.cpp): the clamp of a position into an axis, Keys' cubic weight, the band of an axis
// and the 1D taps of a position, each in taps.py's order of operations (so that every builder gives the numpy formulation's weights bit for bit).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace lftorch_taps {

inline double clamp(double k, int64_t size) {  // np.clip(k, 0, size - 1)
    return k < 0 ? 0.0 : (k > size - 1 ? double(size - 1) : k);
}

// Keys' cubic weight on its two pieces, taps.py's keys_near (|t| <= 1) and keys_far (1 < |t| < 2), for t already
// non-negative: T a double, a float, or a vector of floats (GCC/clang vector types, element-wise) with A its element.
template <typename T, typename A>
inline T keys_near(T t, A a) {
    return ((a + 2) * t - (a + 3)) * t * t + 1;
}

template <typename T, typename A>
inline T keys_far(T t, A a) {
    return ((a * t - 5 * a) * t + 8 * a) * t - 4 * a;
}

inline double cubic(double t, double a) {  // taps.py's cubic
    t = std::fabs(t);
    if (t <= 1) return keys_near(t, a);
    if (t < 2) return keys_far(t, a);
    return 0.0;
}

// taps.py's in_band on one axis: a position i of an axis of n samples has data within the band's slack.
inline bool in_band(double i, int64_t n, double slack) {
    return i >= -0.5 - slack && i <= n - 0.5 + slack;
}

// taps.py's _taps_1d of a position k already clamped into an axis of `size` samples, in mode 0 (nearest), 1
// (bilinear) or 2 (bicubic): `count` taps (taps.py's TAPS_PER_AXIS of the mode, which the callers pass) from floor(k)
// (bilinear) or floor(k) − 1 (bicubic), their indices clamped to the edge; a k within `slack` of a whole number
// snaps to it first, so that a position meant to be exact reads one sample.
inline void taps_1d(double k, int64_t size, int mode, int64_t count, double slack, double cubic_a, int64_t* index,
                    double* weight) {
    if (mode == 0) {
        index[0] = std::min<int64_t>(static_cast<int64_t>(std::floor(k + (0.5 + slack))), size - 1);
        weight[0] = 1.0;
        return;
    }
    const double near = std::nearbyint(k);
    if (std::fabs(k - near) <= slack) k = near;
    const double base = std::floor(k);
    for (int64_t o = 0; o < count; ++o) {
        const double at = base + (mode == 1 ? double(o) : o - 1.0);
        index[o] = static_cast<int64_t>(clamp(at, size));
        weight[o] = mode == 1 ? (o == 0 ? 1 - (k - base) : k - base) : cubic(k - at, cubic_a);
    }
}

}  // namespace lftorch_taps
