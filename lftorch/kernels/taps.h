// taps.py's interpolation rules in C++, shared by the kernels that build taps (tables.cpp, gather.cpp) and the
// depth-guided way back (depth.cpp): the clamp of a position into an axis and Keys' cubic weight, each in taps.py's
// order of operations (so that every builder gives the numpy formulation's weights bit for bit).
#pragma once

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

}  // namespace lftorch_taps
