// taps.py's interpolation rules in C++, shared by the kernels that build taps (tables.cpp, gather.cpp): the clamp of
// a position into an axis and Keys' cubic weight, each in taps.py's order of operations (so that every builder gives
// the numpy formulation's weights bit for bit).
#pragma once

#include <cmath>
#include <cstdint>

namespace lftorch_taps {

inline double clamp(double k, int64_t size) {  // np.clip(k, 0, size - 1)
    return k < 0 ? 0.0 : (k > size - 1 ? double(size - 1) : k);
}

inline double cubic(double t, double a) {  // taps.py's cubic
    t = std::fabs(t);
    if (t <= 1) return ((a + 2) * t - (a + 3)) * t * t + 1;
    if (t < 2) return ((a * t - 5 * a) * t + 8 * a) * t - 4 * a;
    return 0.0;
}

}  // namespace lftorch_taps
