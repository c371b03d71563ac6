// lftorch's depth-guided way back (lftorch/depth_translation.py), one ray at a time: the surface a ray meets (the
// map splatted onto the rays' directions for a seed the map confirms, else the march through the disparity range;
// then the fixed point) and the visibility-weighted sum over its direction taps.
// It follows the torch path's arithmetic operation for operation in float32 (the same reads, the same order of
// sums), so that both give the same surfaces and the same sums up to the last bit of exp; the torch path is the
// autograd path, this one the fast path where no gradient is needed. A ray stops marching at the first surface it
// meets (the torch path marches every ray to the end and keeps the first).
// Threads: the rays' rows (b, r) are split into one contiguous block per thread (std::thread). A tap's channels go
// four at a time (GCC/clang vector types: element-wise, so each channel is rounded as in the scalar order).
// Seeded rays go eight of a row at a time where the build has AVX2 (the seed's check and the fixed point; each
// lane's operations the scalar ones, so every path gives the same bits: tests/test_kernel_paths.py).
// Errors never cross the C ABI: the entry points catch every C++ exception and return a status with a message.
#include "c_abi.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <exception>
#include <new>
#include <thread>
#include <vector>

#if defined(__AVX2__)
#include <immintrin.h>
#endif

namespace {

// The disparity map and how rays are marched through it (surface_disparity's arguments), as depth.py's _March lays
// it out.
struct March {
    const float* disp;     // (batch, ny, nx)
    const uint8_t* edge;   // (batch, ny, nx): 1 on an occluding edge
    int64_t batch, ny, nx;
    const float* nearest;  // (batch,): the map's nearest and farthest disparity
    const float* farthest;
    int64_t count;         // samples of the march
    int64_t steps;         // false-position steps
    float tolerance;       // VISIBILITY_TOLERANCE
    float nearer;          // +1 or -1
    int32_t has_y;         // 1: u_y = (a·u + b)/(c·u + d); 0: u_y = u
    float ya, yb, yc, yd;
};

// A march and what one call derives from it for every ray.
struct Surface : March {
    const float* shares;  // (count,): sample m lies at nearest + (farthest - nearest)·shares[m]
    const float* tiles;   // (batch, tiles_y, tiles_x): the nearest disparity (times `nearer`) of each TILE² block
    int64_t tiles_y, tiles_x;
};

constexpr int64_t TILE = 16;

// The nearest disparity of each TILE×TILE block of every map, times `nearer` (the largest such value).
std::vector<float> tile_maxima(const float* disp, int64_t batch, int64_t ny, int64_t nx, float nearer,
                               int64_t tiles_y, int64_t tiles_x) {
    std::vector<float> tiles(batch * tiles_y * tiles_x, -INFINITY);
    for (int64_t b = 0; b < batch; ++b)
        for (int64_t y = 0; y < ny; ++y)
            for (int64_t x = 0; x < nx; ++x) {
                float& tile = tiles[(b * tiles_y + y / TILE) * tiles_x + x / TILE];
                tile = std::max(tile, nearer * disp[(b * ny + y) * nx + x]);
            }
    return tiles;
}

inline float to_y(const Surface& s, float u) { return s.has_y ? (s.ya * u + s.yb) / (s.yc * u + s.yd) : u; }

// v clamped to [0, hi]; NaN (a ray through the pole of a degenerate y-disparity) to 0, so that no read strays
inline float clamp(float v, float hi) { return v > 0.0f ? (v < hi ? v : hi) : 0.0f; }

// The map read at hogel (hx, hy), the position clamped to the view: the nearest hogel (ties to even, as
// torch.round), or bilinear.
inline float read_nearest(const float* map, int64_t ny, int64_t nx, float hx, float hy) {
    const int64_t x = static_cast<int64_t>(std::nearbyint(clamp(hx, static_cast<float>(nx - 1))));
    const int64_t y = static_cast<int64_t>(std::nearbyint(clamp(hy, static_cast<float>(ny - 1))));
    return map[y * nx + x];
}

inline uint8_t read_nearest(const uint8_t* map, int64_t ny, int64_t nx, float hx, float hy) {
    const int64_t x = static_cast<int64_t>(std::nearbyint(clamp(hx, static_cast<float>(nx - 1))));
    const int64_t y = static_cast<int64_t>(std::nearbyint(clamp(hy, static_cast<float>(ny - 1))));
    return map[y * nx + x];
}

inline float read_bilinear(const float* map, int64_t ny, int64_t nx, float hx, float hy) {
    const float x = clamp(hx, static_cast<float>(nx - 1)), y = clamp(hy, static_cast<float>(ny - 1));
    const float x0 = std::floor(x), y0 = std::floor(y);
    const float fx = x - x0, fy = y - y0;
    const int64_t ix = static_cast<int64_t>(x0), iy = static_cast<int64_t>(y0);
    const int64_t jx = std::min(ix + 1, nx - 1), jy = std::min(iy + 1, ny - 1);
    const float top = map[iy * nx + ix] * (1.0f - fx) + map[iy * nx + jx] * fx;
    const float bottom = map[jy * nx + ix] * (1.0f - fx) + map[jy * nx + jx] * fx;
    return top * (1.0f - fy) + bottom * fy;
}

// U read bilinearly, at the nearest hogel across an occluding edge.
inline float smooth(const Surface& s, const float* disp, const uint8_t* edge, float hx, float hy) {
    return read_nearest(edge, s.ny, s.nx, hx, hy) > 0 ? read_nearest(disp, s.ny, s.nx, hx, hy)
                                                      : read_bilinear(disp, s.ny, s.nx, hx, hy);
}

// The march's shares m / (count − 1), rounded to float as torch rounds a Python float scalar.
std::vector<float> march_shares(int64_t count) {
    std::vector<float> shares(count);
    for (int64_t m = 0; m < count; ++m)
        shares[m] = static_cast<float>(static_cast<double>(m) / static_cast<double>(std::max<int64_t>(count - 1, 1)));
    return shares;
}

// The nearest disparity (times `nearer`) under the box that holds every hogel the ray h = p + q·u reads at
// disparities between `near` and `far` (nearest hogels, clamped to the view), a hogel's margin added; +inf where
// the box is not finite.
float nearest_under(const Surface& s, int64_t b, float px, float qx, float py, float qy, float near, float far) {
    const float x0 = px + qx * near, x1 = px + qx * far;
    const float y0 = py + qy * to_y(s, near), y1 = py + qy * to_y(s, far);
    if (!(std::isfinite(x0) && std::isfinite(x1) && std::isfinite(y0) && std::isfinite(y1))) return INFINITY;
    const float last_x = static_cast<float>(s.nx - 1), last_y = static_cast<float>(s.ny - 1);
    const int64_t xa = static_cast<int64_t>(clamp(std::floor(std::min(x0, x1)) - 1, last_x)) / TILE;
    const int64_t xb = static_cast<int64_t>(clamp(std::ceil(std::max(x0, x1)) + 1, last_x)) / TILE;
    const int64_t ya = static_cast<int64_t>(clamp(std::floor(std::min(y0, y1)) - 1, last_y)) / TILE;
    const int64_t yb = static_cast<int64_t>(clamp(std::ceil(std::max(y0, y1)) + 1, last_y)) / TILE;
    float bound = -INFINITY;
    for (int64_t y = ya; y <= yb; ++y)
        for (int64_t x = xa; x <= xb; ++x) bound = std::max(bound, s.tiles[(b * s.tiles_y + y) * s.tiles_x + x]);
    return bound;
}

// What the march finds on one ray: the step [lo, hi] it met a surface in, or the far side `hidden` where none.
struct Bracket {
    bool found;
    float lo, hi, hidden;
};

// The march of the ray h = p + q·u through the map's disparity range (surface_disparity's).
Bracket march(const Surface& s, int64_t b, float px, float qx, float py, float qy) {
    const float* disp = s.disp + b * s.ny * s.nx;
    const float near = s.nearest[b], far = s.farthest[b];
    const float span = far - near;
    float lo = far, hi = far, hidden = far;
    bool found = false;
    float u0 = 0, v0 = 0, g0 = 0;
    auto at = [&](float u) { return read_nearest(disp, s.ny, s.nx, px + qx * u, py + qy * to_y(s, u)); };
    // Every read of this ray (at disparities between the map's ends) lies in its segment's bounding box: no sample
    // nearer than the box's nearest disparity by more than half the tolerance meets a surface, clips or enters an
    // edge, or passes one. The march starts at the last of those (as the previous sample), with the torch path's
    // result. The samples' nearness falls monotonically along the march (each operation rounds monotonically), so
    // those samples are a prefix, found by bisection.
    const float bound = nearest_under(s, b, px, qx, py, qy, near, far) + s.tolerance / 2;
    const int64_t start = std::partition_point(s.shares, s.shares + s.count, [&](float share) {
                              return s.nearer * (near + span * share) > bound;
                          }) - s.shares;
    if (start == s.count) return {false, lo, hi, hidden};  // (a map nearer than itself: never, but no read strays)
    if (start > 0) {
        u0 = near + span * s.shares[start - 1];
        v0 = at(u0);
        g0 = s.nearer * (v0 - u0);
    }
    for (int64_t m = start; m < s.count && !found; ++m) {
        const float u = near + span * s.shares[m];
        const float v = at(u);
        const float g = s.nearer * (v - u);
        if (m == 0) {
            found = g >= 0;
            if (found) lo = hi = u;
        } else if (g0 < 0 && s.nearer * (v0 - u) >= 0 && std::fabs(at(v0) - v0) <= s.tolerance / 2) {
            lo = v0, hi = u0, found = true;  // the ray clips an edge: it meets the previous sample's surface
        } else if (g >= 0 && g0 < 0) {
            if (std::fabs(v - v0) <= 2 * s.tolerance) {
                lo = u, hi = u0, found = true;
            } else if (s.nearer * (u0 - v) >= 0 && std::fabs(at(v) - v) <= s.tolerance / 2) {
                lo = v, hi = u0, found = true;  // across a jump: the occluder's side
            } else {
                hidden = v0;  // behind the occluder
            }
        }
        u0 = u, v0 = v, g0 = g;
    }
    return {found, lo, hi, hidden};
}

// The fixed point u <- U(p + q·u) from lo, while it stays within the tolerance of the step [lo, hi]; `held`: whether
// every step stayed.
float settle(const Surface& s, int64_t b, float px, float qx, float py, float qy, float lo, float hi, bool& held) {
    const float* disp = s.disp + b * s.ny * s.nx;
    const uint8_t* edge = s.edge + b * s.ny * s.nx;
    float u = lo;
    held = true;
    for (int64_t step = 0; step < s.steps; ++step) {
        const float ahead = smooth(s, disp, edge, px + qx * u, py + qy * to_y(s, u));
        if (!(s.nearer * (ahead - lo) >= -s.tolerance && s.nearer * (hi - ahead) >= -s.tolerance)) {
            held = false;  // u stays as it is, so every later step reads the same and stays out too
            break;
        }
        u = ahead;
    }
    return u;
}

// The disparity of the surface the ray h = p + q·u meets first, by the march (surface_disparity).
float surface(const Surface& s, int64_t b, float px, float qx, float py, float qy) {
    const Bracket m = march(s, b, px, qx, py, qy);
    bool held;
    return m.found ? settle(s, b, px, qx, py, qy, m.lo, m.hi, held) : m.hidden;
}

// Whether the ray h = p + q·u stays on the view between the map's ends (else it meets the map's edge continued).
bool on_view(const Surface& s, int64_t b, float px, float qx, float py, float qy) {
    const float last_x = static_cast<float>(s.nx - 1), last_y = static_cast<float>(s.ny - 1);
    for (const float end : {s.nearest[b], s.farthest[b]}) {
        const float hx = px + qx * end, hy = py + qy * to_y(s, end);
        if (!(hx >= 0 && hx <= last_x && hy >= 0 && hy <= last_y)) return false;
    }
    return true;
}

// The same from the splat's seed `w` (its disparity times `nearer`; -inf: none): where the ray stays on the view,
// the map has the seed's disparity within the tolerance at the ray's point of that disparity and the fixed point from
// there stays, that; else the march.
float seeded_surface(const Surface& s, int64_t b, float px, float qx, float py, float qy, float w) {
    if (std::isfinite(w) && on_view(s, b, px, qx, py, qy)) {
        const float seed = s.nearer * w;
        const float value = read_nearest(s.disp + b * s.ny * s.nx, s.ny, s.nx, px + qx * seed,
                                         py + qy * to_y(s, seed));
        bool held;
        const float u = settle(s, b, px, qx, py, qy, value, value, held);
        if (std::fabs(value - seed) <= s.tolerance && held) return u;
    }
    return surface(s, b, px, qx, py, qy);
}


#if defined(__AVX2__)
// Eight rays of one row at a time (AVX2, also on the AVX-512 path): the functions above lane by lane, each operation
// the scalar one in float32 (-ffp-contract=off: no fused multiply-add), so every lane is the scalar code's bit for
// bit. The map's reads go through an index array (no hardware gathers: see fused.cpp's load8).

// clamp: v > 0 ? (v < hi ? v : hi) : 0, NaN to 0
inline __m256 clamp8(__m256 v, float hi) {
    const __m256 top = _mm256_set1_ps(hi);
    return _mm256_and_ps(_mm256_blendv_ps(top, v, _mm256_cmp_ps(v, top, _CMP_LT_OQ)),
                         _mm256_cmp_ps(v, _mm256_setzero_ps(), _CMP_GT_OQ));
}

inline __m256 to_y8(const Surface& s, __m256 u) {
    if (!s.has_y) return u;
    return _mm256_div_ps(_mm256_add_ps(_mm256_mul_ps(_mm256_set1_ps(s.ya), u), _mm256_set1_ps(s.yb)),
                         _mm256_add_ps(_mm256_mul_ps(_mm256_set1_ps(s.yc), u), _mm256_set1_ps(s.yd)));
}

// map[index[k]] for the eight lanes
inline __m256 read8(const float* map, __m256i index) {
    alignas(32) int32_t at[8];
    alignas(32) float v[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(at), index);
    for (int k = 0; k < 8; ++k) v[k] = map[at[k]];
    return _mm256_load_ps(v);
}

// the index y·nx + x of the nearest hogel of the clamped positions (ties to even, as std::nearbyint)
inline __m256i nearest8(const Surface& s, __m256 cx, __m256 cy) {
    constexpr int even = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
    const __m256i x = _mm256_cvttps_epi32(_mm256_round_ps(cx, even));
    const __m256i y = _mm256_cvttps_epi32(_mm256_round_ps(cy, even));
    return _mm256_add_epi32(_mm256_mullo_epi32(y, _mm256_set1_epi32(static_cast<int32_t>(s.nx))), x);
}

// smooth: U read bilinearly, at the nearest hogel across an occluding edge
inline __m256 smooth8(const Surface& s, const float* disp, const uint8_t* edge, __m256 hx, __m256 hy) {
    const __m256 x = clamp8(hx, static_cast<float>(s.nx - 1)), y = clamp8(hy, static_cast<float>(s.ny - 1));
    const __m256i near = nearest8(s, x, y);
    alignas(32) int32_t at[8];
    alignas(32) float on_edge[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(at), near);
    for (int k = 0; k < 8; ++k) on_edge[k] = edge[at[k]] > 0 ? 1.0f : 0.0f;
    const __m256 x0 = _mm256_floor_ps(x), y0 = _mm256_floor_ps(y);
    const __m256 fx = _mm256_sub_ps(x, x0), fy = _mm256_sub_ps(y, y0), one = _mm256_set1_ps(1.0f);
    const __m256i ix = _mm256_cvttps_epi32(x0), iy = _mm256_cvttps_epi32(y0), step = _mm256_set1_epi32(1);
    const __m256i jx = _mm256_min_epi32(_mm256_add_epi32(ix, step), _mm256_set1_epi32(static_cast<int32_t>(s.nx - 1)));
    const __m256i jy = _mm256_min_epi32(_mm256_add_epi32(iy, step), _mm256_set1_epi32(static_cast<int32_t>(s.ny - 1)));
    const __m256i width = _mm256_set1_epi32(static_cast<int32_t>(s.nx));
    const __m256i top_row = _mm256_mullo_epi32(iy, width), bottom_row = _mm256_mullo_epi32(jy, width);
    const __m256 gx = _mm256_sub_ps(one, fx), gy = _mm256_sub_ps(one, fy);
    const __m256 top = _mm256_add_ps(_mm256_mul_ps(read8(disp, _mm256_add_epi32(top_row, ix)), gx),
                                     _mm256_mul_ps(read8(disp, _mm256_add_epi32(top_row, jx)), fx));
    const __m256 bottom = _mm256_add_ps(_mm256_mul_ps(read8(disp, _mm256_add_epi32(bottom_row, ix)), gx),
                                        _mm256_mul_ps(read8(disp, _mm256_add_epi32(bottom_row, jx)), fx));
    const __m256 bilinear = _mm256_add_ps(_mm256_mul_ps(top, gy), _mm256_mul_ps(bottom, fy));
    return _mm256_blendv_ps(bilinear, read8(disp, near),
                            _mm256_cmp_ps(_mm256_load_ps(on_edge), _mm256_setzero_ps(), _CMP_GT_OQ));
}

// seeded_surface's seed, check and fixed point for the eight rays (px, qx; py, qy: the row's) from the seeds w: the
// settled disparities, and in `held` the lanes whose seed holds (the others are marched by the caller).
inline __m256 seeded8(const Surface& s, int64_t b, __m256 px, __m256 qx, float py, float qy, __m256 w, __m256& held) {
    const float* disp = s.disp + b * s.ny * s.nx;
    const uint8_t* edge = s.edge + b * s.ny * s.nx;
    const __m256 sign = _mm256_set1_ps(-0.0f), infinite = _mm256_set1_ps(INFINITY);
    const __m256 zero = _mm256_setzero_ps(), last_x = _mm256_set1_ps(static_cast<float>(s.nx - 1));
    const float last_y = static_cast<float>(s.ny - 1);
    __m256 ok = _mm256_cmp_ps(_mm256_andnot_ps(sign, w), infinite, _CMP_LT_OQ);  // std::isfinite
    for (const float end : {s.nearest[b], s.farthest[b]}) {  // on_view
        const __m256 hx = _mm256_add_ps(px, _mm256_mul_ps(qx, _mm256_set1_ps(end)));
        const float hy = py + qy * to_y(s, end);
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(hx, zero, _CMP_GE_OQ));
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(hx, last_x, _CMP_LE_OQ));
        if (!(hy >= 0 && hy <= last_y)) ok = zero;
    }
    const __m256 nearer = _mm256_set1_ps(s.nearer), tolerance = _mm256_set1_ps(s.tolerance);
    const __m256 seed = _mm256_mul_ps(nearer, w);
    const __m256 x = clamp8(_mm256_add_ps(px, _mm256_mul_ps(qx, seed)), static_cast<float>(s.nx - 1));
    const __m256 hy = _mm256_add_ps(_mm256_set1_ps(py), _mm256_mul_ps(_mm256_set1_ps(qy), to_y8(s, seed)));
    const __m256 y = clamp8(hy, last_y);
    const __m256 value = read8(disp, nearest8(s, x, y));
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_andnot_ps(sign, _mm256_sub_ps(value, seed)), tolerance, _CMP_LE_OQ));
    // settle from lo = hi = value
    const __m256 below = _mm256_xor_ps(sign, tolerance);  // -tolerance
    __m256 u = value;
    held = ok;
    for (int64_t step = 0; step < s.steps && _mm256_movemask_ps(held); ++step) {
        const __m256 ahead = smooth8(s, disp, edge, _mm256_add_ps(px, _mm256_mul_ps(qx, u)),
                                     _mm256_add_ps(_mm256_set1_ps(py), _mm256_mul_ps(_mm256_set1_ps(qy), to_y8(s, u))));
        const __m256 in = _mm256_and_ps(
            _mm256_cmp_ps(_mm256_mul_ps(nearer, _mm256_sub_ps(ahead, value)), below, _CMP_GE_OQ),
            _mm256_cmp_ps(_mm256_mul_ps(nearer, _mm256_sub_ps(value, ahead)), below, _CMP_GE_OQ));
        held = _mm256_and_ps(held, in);
        u = _mm256_blendv_ps(u, ahead, held);
    }
    return u;
}
#endif

// One row of rays (px, qx: its columns; py, qy: the row's) from the seeds w, into out (w and out may be the same):
// seeded_surface of each, eight at a time where the CPU has AVX2.
void seeded_row(const Surface& s, int64_t b, const float* px, const float* qx, float py, float qy, const float* w,
                int64_t cols, float* out) {
    int64_t k = 0;
#if defined(__AVX2__)
    if (s.ny * s.nx <= INT32_MAX)  // (the lanes index the map in 32 bits)
        for (; k + 8 <= cols; k += 8) {
            __m256 held;
            const __m256 u = seeded8(s, b, _mm256_loadu_ps(px + k), _mm256_loadu_ps(qx + k), py, qy,
                                     _mm256_loadu_ps(w + k), held);
            _mm256_storeu_ps(out + k, u);
            for (int mask = ~_mm256_movemask_ps(held) & 0xff; mask; mask &= mask - 1) {
                const int lane = __builtin_ctz(mask);
                out[k + lane] = surface(s, b, px[k + lane], qx[k + lane], py, qy);
            }
        }
#endif
    for (; k < cols; ++k) out[k] = seeded_surface(s, b, px[k], qx[k], py, qy, w[k]);
}

// (p0, p1, q0, q1) of direction a's lines h = p + q·u along the hogel index i (p = p0 + p1·i, q = q0 + q1·i), from
// the lines p, q (n hogels × count directions, hogel-major) (_hogel_affine).
void hogel_affine(const float* p, const float* q, int64_t n, int64_t count, int64_t a, float* c) {
    c[0] = p[a], c[2] = q[a];
    c[1] = n == 1 ? 1.0f : p[count + a] - p[a];
    c[3] = n == 1 ? 0.0f : q[count + a] - q[a];
}

// The hogel i (its index, a float) whose line h = p0 + p1·i + (q0 + q1·i)·u passes through h at disparity u,
// rounded to the nearest (coefficients c of hogel_affine).
inline float hogel_of(float h, const float* c, float u) {
    return std::nearbyint((h - c[0] - c[2] * u) / (c[1] + c[3] * u));
}

#if defined(__AVX2__)
// hogel_of for eight lanes
inline __m256 hogel_of8(__m256 h, const float* c, __m256 u) {
    const __m256 along = _mm256_sub_ps(_mm256_sub_ps(h, _mm256_set1_ps(c[0])), _mm256_mul_ps(_mm256_set1_ps(c[2]), u));
    const __m256 across = _mm256_add_ps(_mm256_set1_ps(c[1]), _mm256_mul_ps(_mm256_set1_ps(c[3]), u));
    return _mm256_round_ps(_mm256_div_ps(along, across), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
}
#endif

// The centre view's points forward-warped onto one direction's hogels (hogels_y × hogels_x, coefficients cx, cy of
// hogel_affine), the nearer winning: grid holds each hogel's nearest disparity times `nearer`, -inf where none
// (_splat).
void splat(const Surface& s, int64_t b, const float* cx, const float* cy, int64_t hogels_x, int64_t hogels_y,
           float* grid) {
    const float* disp = s.disp + b * s.ny * s.nx;
    std::fill(grid, grid + hogels_y * hogels_x, -INFINITY);
    const float last_x = static_cast<float>(hogels_x - 1), last_y = static_cast<float>(hogels_y - 1);
    const auto put = [&](float ix, float iy, float u) {  // the point of disparity u onto hogel (ix, iy), if any
        if (!(ix >= 0 && ix <= last_x && iy >= 0 && iy <= last_y)) return;
        float& cell = grid[static_cast<int64_t>(iy) * hogels_x + static_cast<int64_t>(ix)];
        cell = std::max(cell, s.nearer * u);
    };
    for (int64_t y = 0; y < s.ny; ++y) {
        const float* row = disp + y * s.nx;
        int64_t x = 0;
#if defined(__AVX2__)
        const __m256 lanes = _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7), hy = _mm256_set1_ps(static_cast<float>(y));
        for (; x + 8 <= s.nx; x += 8) {  // eight points at a time, each lane the scalar operations
            const __m256 u = _mm256_loadu_ps(row + x), u_y = to_y8(s, u);
            const __m256 hx = _mm256_add_ps(_mm256_set1_ps(static_cast<float>(x)), lanes);  // (exact below 2^24)
            alignas(32) float ix[8], iy[8], us[8];
            _mm256_store_ps(ix, hogel_of8(hx, cx, u));
            _mm256_store_ps(iy, hogel_of8(hy, cy, u_y));
            _mm256_store_ps(us, u);
            for (int k = 0; k < 8; ++k) put(ix[k], iy[k], us[k]);
        }
#endif
        for (; x < s.nx; ++x) {
            const float u = row[x], u_y = to_y(s, u);
            put(hogel_of(static_cast<float>(x), cx, u), hogel_of(static_cast<float>(y), cy, u_y), u);
        }
    }
}

// Each hogel's seed from the splat's grid, into seeds: its 3×3 neighbourhood's nearest where that is nearer by more
// than a jump (a crack: no point, or one from behind the surface), else its own (_splat). The neighbourhood's
// maximum by rows, then by columns (rows: a row's maxima over three columns).
void seed_grid(const float* grid, int64_t hogels_x, int64_t hogels_y, float jump, float* rows, float* seeds) {
    for (int64_t y = 0; y < hogels_y; ++y)
        for (int64_t x = 0; x < hogels_x; ++x) {
            const float* at = grid + y * hogels_x + x;
            const float left = x > 0 ? at[-1] : -INFINITY, right = x + 1 < hogels_x ? at[1] : -INFINITY;
            rows[y * hogels_x + x] = std::max(std::max(left, at[0]), right);
        }
    for (int64_t y = 0; y < hogels_y; ++y)
        for (int64_t x = 0; x < hogels_x; ++x) {
            const float* at = rows + y * hogels_x + x;
            const float up = y > 0 ? at[-hogels_x] : -INFINITY, down = y + 1 < hogels_y ? at[hogels_x] : -INFINITY;
            const float nearest = std::max(std::max(up, at[0]), down), own = grid[y * hogels_x + x];
            seeds[y * hogels_x + x] = nearest - own > jump ? nearest : own;
        }
}

// One axis of the rays: their lines h = p + q·u, each (batch, n).
struct Lines {
    const float* p;
    const float* q;
    int64_t n;
};

// items split into one contiguous block per thread. An exception in any block is rethrown here once every thread is
// joined (none escapes a thread: that would terminate the process); a thread that cannot start leaves its block to
// the caller.
template <typename Body>
void parallel(int64_t items, int threads, Body body) {
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>(threads, items));
    std::vector<std::exception_ptr> errors(n);
    auto block = [&](int64_t t) {
        try {
            body(items * t / n, items * (t + 1) / n);
        } catch (...) {
            errors[t] = std::current_exception();
        }
    };
    std::vector<std::thread> pool;
    pool.reserve(n - 1);
    int64_t started = 1;
    for (; started < n; ++started) {
        try {
            pool.emplace_back(block, started);
        } catch (...) {  // no thread to be had
            break;
        }
    }
    for (int64_t t = started; t < n; ++t) block(t);
    block(0);
    for (auto& thread : pool) thread.join();
    for (const auto& error : errors)
        if (error) std::rethrow_exception(error);
}

// Four channels of one sample.
typedef float Lanes __attribute__((vector_size(16)));

inline Lanes load_lanes(const float* from) {
    Lanes v;
    std::memcpy(&v, from, sizeof v);
    return v;
}

// The source and the taps of the way back (_guided's arguments), as depth.py's _Guided lays them out.
struct Guided {
    const float* stack;  // (batch, rows·cols, groups·4): the light field and its rays' own surface as channel
                         // `channels`, channels last, zero-padded to whole groups of four
    int64_t channels, hogels_y, hogels_x, dirs_y, dirs_x;
    const float* taps_x;  // (batch, dirs_x, 4): (p0, p1, q0, q1) per source direction
    const float* taps_y;  // (batch, dirs_y, 4)
    const double* j_x;    // (batch, K): the planar source direction of each column
    const double* j_y;    // (batch, R)
    int32_t nearest;      // 1: mode "nearest"
    const float* planar;    // (batch, channels, R, K): the planar translation, blended in with the weight
    const float* has_data;  // (batch, R, K) times
    float planar_weight;    // (_PLANAR_WEIGHT): blend
    float* out;             // (batch, channels, R, K): (sum + blend·planar) / max(weight + blend, 1e-30)
    float* confidence;      // (batch, R, K): min(weight, 1)
    int64_t groups() const { return channels / 4 + 1; }  // of four channels each, in `stack`
};

struct Tap {
    int64_t index;
    float weight;
};

// _direction_taps: the source directions a fractional direction j reads, clamped to the edge.
int direction_taps(double j, int64_t count, int nearest, Tap* taps) {
    j = std::min(std::max(j, 0.0), static_cast<double>(count - 1));
    if (nearest) {
        taps[0] = {std::min(static_cast<int64_t>(std::floor(j + 0.5)), count - 1), 1.0f};
        return 1;
    }
    const double below = std::min(std::floor(j), static_cast<double>(std::max<int64_t>(count - 2, 0)));
    const double part = j - below;
    const int64_t index = static_cast<int64_t>(below);
    taps[0] = {index, static_cast<float>(1 - part)};
    taps[1] = {std::min(index + 1, count - 1), static_cast<float>(part)};
    return 2;
}

// The visibility-weighted sum over the direction taps of one ray (b, r, k) that meets the surface at u.
void guided_ray(const Surface& s, const Guided& g, const Lines& x, const Lines& y, int64_t b, int64_t r, int64_t k,
                Lanes* sample, Lanes* total) {
    const float px = x.p[b * x.n + k], qx = x.q[b * x.n + k], py = y.p[b * y.n + r], qy = y.q[b * y.n + r];
    const float u = surface(s, b, px, qx, py, qy);
    const float u_y = to_y(s, u);
    const float h_x = px + qx * u, h_y = py + qy * u_y;
    const int64_t width = g.hogels_x * g.dirs_x, plane = g.hogels_y * g.dirs_y * width;
    const int64_t depth = g.groups() * 4;
    const float* stack = g.stack + b * depth * plane;
    Tap taps_x[2], taps_y[2];
    const int nx_taps = direction_taps(g.j_x[b * x.n + k], g.dirs_x, g.nearest, taps_x);
    const int ny_taps = direction_taps(g.j_y[b * y.n + r], g.dirs_y, g.nearest, taps_y);
    const int64_t rays = y.n * x.n, ray = r * x.n + k;
    float weight = 0;
    for (int64_t c = 0; c < g.groups(); ++c) total[c] = Lanes{0.0f, 0.0f, 0.0f, 0.0f};
    for (int tx = 0; tx < nx_taps; ++tx) {
        const float* cx = g.taps_x + (b * g.dirs_x + taps_x[tx].index) * 4;
        const float i_x = (h_x - cx[0] - cx[2] * u) / (cx[1] + cx[3] * u);
        for (int ty = 0; ty < ny_taps; ++ty) {
            const float* cy = g.taps_y + (b * g.dirs_y + taps_y[ty].index) * 4;
            const float i_y = (h_y - cy[0] - cy[2] * u_y) / (cy[1] + cy[3] * u_y);
            const bool inside = i_x >= -0.5f && i_x <= g.hogels_x - 0.5f && i_y >= -0.5f && i_y <= g.hogels_y - 0.5f;
            const float direction_weight = taps_x[tx].weight * taps_y[ty].weight;
            if (!inside || direction_weight == 0.0f) continue;  // a weight of 0: the torch path adds 0 (same sums)
            const float sx = clamp(i_x, static_cast<float>(g.hogels_x - 1));
            const float sy = clamp(i_y, static_cast<float>(g.hogels_y - 1));
            const int64_t jx = taps_x[tx].index, jy = taps_y[ty].index;
            // _sample: the corners in the torch path's order, each term added as it does
            int64_t index[4];
            float corner[4];
            int corners;
            if (g.nearest) {
                index[0] = (static_cast<int64_t>(std::floor(sy + 0.5f)) * g.dirs_y + jy) * width +
                           static_cast<int64_t>(std::floor(sx + 0.5f)) * g.dirs_x + jx;
                corners = 1;
            } else {
                const float x0 = std::floor(sx), y0 = std::floor(sy);
                const float fx = sx - x0, fy = sy - y0;
                const float x1 = std::min(x0 + 1, static_cast<float>(g.hogels_x - 1));
                const float y1 = std::min(y0 + 1, static_cast<float>(g.hogels_y - 1));
                const float xs[4] = {x0, x1, x0, x1}, ys[4] = {y0, y0, y1, y1};
                corner[0] = (1 - fx) * (1 - fy), corner[1] = fx * (1 - fy), corner[2] = (1 - fx) * fy;
                corner[3] = fx * fy;
                for (int q = 0; q < 4; ++q)
                    index[q] = (static_cast<int64_t>(ys[q]) * g.dirs_y + jy) * width +
                               static_cast<int64_t>(xs[q]) * g.dirs_x + jx;
                corners = 4;
            }
            for (int64_t c = 0; c < g.groups(); ++c) {
                const float* from = stack + 4 * c;
                Lanes value = load_lanes(from + index[0] * depth);
                if (!g.nearest) value = value * corner[0];
                for (int q = 1; q < corners; ++q) value = value + load_lanes(from + index[q] * depth) * corner[q];
                sample[c] = value;
            }
            const float miss = (sample[g.channels / 4][g.channels % 4] - u) / s.tolerance;
            const float seen = std::exp(-(miss * miss));
            const float w = direction_weight * seen;
            for (int64_t c = 0; c < g.groups(); ++c) total[c] = total[c] + w * sample[c];
            weight = weight + w;
        }
    }
    g.confidence[b * rays + ray] = std::min(weight, 1.0f);
    const float blend = g.has_data[b * rays + ray] * g.planar_weight;
    const float denominator = std::max(weight + blend, 1e-30f);
    const int64_t first = b * g.channels * rays + ray;
    for (int64_t c = 0; c < g.channels; ++c)
        g.out[first + c * rays] = (total[c / 4][c % 4] + blend * g.planar[first + c * rays]) / denominator;
}

// What both entry points share, as depth.py's _Rays lays it out: the march and the rays' lines h = p + q·u,
// (batch, cols) for x and (batch, rows) for y.
struct Rays {
    March march;
    const float *px, *qx;
    int64_t cols;
    const float *py, *qy;
    int64_t rows;
};

// The march's shares and the tiles' nearest disparities of one call, and the Surface that reads them (not copied:
// it points into its own vectors).
struct Marched {
    int64_t tiles_y, tiles_x;
    std::vector<float> shares, tiles;
    Surface s;
    explicit Marched(const March& m)
        : tiles_y((m.ny + TILE - 1) / TILE), tiles_x((m.nx + TILE - 1) / TILE), shares(march_shares(m.count)),
          tiles(tile_maxima(m.disp, m.batch, m.ny, m.nx, m.nearer, tiles_y, tiles_x)),
          s{m, shares.data(), tiles.data(), tiles_y, tiles_x} {}
    Marched(const Marched&) = delete;
};

// One call of lftorch_depth_surface, as depth.py's _SurfaceCall lays it out (one struct, not two dozen positional
// arguments, so that a swapped argument cannot pass silently; `size` catches a Python side out of step with this).
struct SurfaceCall {
    int64_t size;  // sizeof(SurfaceCall) as the caller laid it out
    Rays rays;
    int64_t dirs_x, dirs_y;  // > 0: the rays are whole directions, column h·dirs_x + a and row h·dirs_y + a, each
                             // seeded by the splat; 0: every ray marched
    float* out;              // (batch, rows, cols)
    int32_t threads;
};

// The rays of every direction (b, a_y, a_x) seeded by that direction's splat: first each direction's seeds into out
// (one grid per thread), then each row of rays from its seeds, in place and contiguously.
void run_seeded(const SurfaceCall& c, const Surface& s) {
    const Rays& r = c.rays;
    const int64_t hogels_x = r.cols / c.dirs_x, hogels_y = r.rows / c.dirs_y;
    parallel(r.march.batch * c.dirs_y * c.dirs_x, c.threads, [&](int64_t first, int64_t last) {
        std::vector<float> grid(hogels_y * hogels_x), rows(grid.size()), seeds(grid.size());
        for (int64_t item = first; item < last; ++item) {
            const int64_t b = item / (c.dirs_y * c.dirs_x), a_y = item / c.dirs_x % c.dirs_y, a_x = item % c.dirs_x;
            float cx[4], cy[4];
            hogel_affine(r.px + b * r.cols, r.qx + b * r.cols, hogels_x, c.dirs_x, a_x, cx);
            hogel_affine(r.py + b * r.rows, r.qy + b * r.rows, hogels_y, c.dirs_y, a_y, cy);
            splat(s, b, cx, cy, hogels_x, hogels_y, grid.data());
            seed_grid(grid.data(), hogels_x, hogels_y, 2 * s.tolerance, rows.data(), seeds.data());
            for (int64_t y = 0; y < hogels_y; ++y)
                for (int64_t x = 0; x < hogels_x; ++x)
                    c.out[(b * r.rows + y * c.dirs_y + a_y) * r.cols + x * c.dirs_x + a_x] = seeds[y * hogels_x + x];
        }
    });
    parallel(r.march.batch * r.rows, c.threads, [&](int64_t first, int64_t last) {
        for (int64_t item = first; item < last; ++item) {
            const int64_t b = item / r.rows, row = item % r.rows;
            float* out = c.out + item * r.cols;
            seeded_row(s, b, r.px + b * r.cols, r.qx + b * r.cols, r.py[b * r.rows + row], r.qy[b * r.rows + row],
                       out, r.cols, out);
        }
    });
}

void run_surface(const SurfaceCall& c) {
    const Rays& r = c.rays;
    const Marched m(r.march);
    if (c.dirs_x > 0) return run_seeded(c, m.s);
    parallel(r.march.batch * r.rows, c.threads, [&](int64_t first, int64_t last) {
        for (int64_t item = first; item < last; ++item) {
            const int64_t b = item / r.rows, row = item % r.rows;
            for (int64_t k = 0; k < r.cols; ++k)
                c.out[item * r.cols + k] = surface(m.s, b, r.px[b * r.cols + k], r.qx[b * r.cols + k],
                                                   r.py[b * r.rows + row], r.qy[b * r.rows + row]);
        }
    });
}

// One call of lftorch_depth_guided, as depth.py's _GuidedCall lays it out.
struct GuidedCall {
    int64_t size;  // sizeof(GuidedCall) as the caller laid it out
    Rays rays;
    Guided guided;
    int32_t threads;
};

void run_guided(const GuidedCall& c) {
    const Rays& r = c.rays;
    const Guided& g = c.guided;
    const Marched m(r.march);
    const Lines x{r.px, r.qx, r.cols}, y{r.py, r.qy, r.rows};
    parallel(r.march.batch * r.rows, c.threads, [&](int64_t first, int64_t last) {
        std::vector<Lanes> sample(g.groups()), total(g.groups());
        for (int64_t item = first; item < last; ++item) {
            const int64_t b = item / r.rows, row = item % r.rows;
            for (int64_t k = 0; k < r.cols; ++k) guided_ray(m.s, g, x, y, b, row, k, sample.data(), total.data());
        }
    });
}

// Runs `run` on the call; its C++ errors as a status and a message (none crosses the C ABI).
template <typename Call>
int guarded(void (*run)(const Call&), const Call* call, char* message, int64_t message_size) {
    if (call->size != static_cast<int64_t>(sizeof(Call))) return 5;
    return guard_c_abi([&] { run(*call); }, "the depth kernel's tables", message, message_size);
}

}  // namespace

extern "C" {

// Both entry points return 0 on success; 1 for arguments they do not take; 3 out of memory; 4 another C++ error;
// 5 a call struct of another size. On 3 and 4 `message` (of `message_size` bytes) says what failed.

// The surface each ray (b, r, k) meets: out (batch, R, K). 1 where dirs_x, dirs_y do not divide the columns and rows.
int lftorch_depth_surface(const SurfaceCall* call, char* message, int64_t message_size) {
    if (call->size == static_cast<int64_t>(sizeof(SurfaceCall)) &&
        (call->dirs_x < 0 || call->dirs_y < 0 || (call->dirs_x > 0) != (call->dirs_y > 0) ||
         (call->dirs_x > 0 && (call->rays.cols % call->dirs_x != 0 || call->rays.rows % call->dirs_y != 0))))
        return 1;
    return guarded(run_surface, call, message, message_size);
}

// The way back of the rays (b, r, k): their visibility-weighted sums over their direction taps, the planar
// translation blended in, out (batch, channels, R, K), and the sums' weight at most 1 (batch, R, K).
int lftorch_depth_guided(const GuidedCall* call, char* message, int64_t message_size) {
    const Guided& g = call->guided;
    if (call->size == static_cast<int64_t>(sizeof(GuidedCall)) &&
        (g.dirs_x < 1 || g.dirs_y < 1 || g.hogels_x < 1 || g.hogels_y < 1))
        return 1;
    return guarded(run_guided, call, message, message_size);
}

}  // extern "C"
