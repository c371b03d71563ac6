// lftorch's depth-guided way back (lftorch/depth_translation.py): the surface a ray meets (the map splatted onto
// the rays' directions for a seed the map confirms, else the march through the disparity range; then the fixed
// point) and the visibility-weighted sum over its direction taps (given each ray's surface; RAYS rays of a row at a
// time). It follows the torch path's arithmetic operation for operation in float32 (the same reads, the same order of
// sums), so that both give the same surfaces and the same sums up to an ulp of exp (exp_rays, not std::exp); the
// torch path is the autograd path, this one the fast path where no gradient is needed. A ray stops marching at the
// first surface it meets (the torch path marches every ray to the end and keeps the first).
// Threads: the calling thread and threads kept for the process (pool.h) take the rays' rows (b, r), or the splat's
// directions, in blocks from a shared counter (parallel()). The way back goes RAYS rays at a time (GCC/clang vector
// types: element-wise, so each value is rounded as in the scalar order, in every build): the taps' positions and
// weights, and their reads of a source laid out view by view (depth.py's _layout), a row's corners side by side in
// one load, transposed into channels. Seeded rays go eight of a row at a time where the build has AVX2 (the seed's
// check and the fixed point, a lane's four bilinear hogels and their edge flags in two loads), and so does the fixed
// point of the row's marched rays once the march (one ray at a time) is done; each lane's operations the scalar
// ones, so every path gives the same bits: tests/test_kernel_paths.py.
// Errors never cross the C ABI: the entry points catch every C++ exception and return a status with a message.
#include "c_abi.h"
#include "pool.h"
#include "taps.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <exception>
#include <memory>
#include <new>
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
    const float* tiles;   // (levels_y, levels_x, batch, tiles_y, tiles_x): tile_maxima
    int64_t tiles_y, tiles_x, levels_x;
    const float* corners;  // (batch, ny, nx, 8): SmoothCorners, where the seeded rays go eight at a time (AVX2)
};

constexpr int64_t TILE = 16;

// floor(log2(n)) of n ≥ 1
inline int64_t floor_log2(int64_t n) { return 63 - __builtin_clzll(static_cast<uint64_t>(n)); }

// The nearest disparity of each TILE×TILE block of every map, times `nearer` (the largest such value), and of each
// run of 2^j × 2^i blocks, (levels_y, levels_x, batch, tiles_y, tiles_x): level (j, i) holds the runs [y, y + 2^j)
// × [x, x + 2^i) (cut at the map's end), level (0, 0) the blocks' own. Any box of blocks is then covered by four
// runs of one level (nearest_under): four reads, where a loop over the box's blocks (its trip counts varying from
// ray to ray) cost a mispredicted branch or two per marched ray.
std::vector<float> tile_maxima(const float* disp, int64_t batch, int64_t ny, int64_t nx, float nearer,
                               int64_t tiles_y, int64_t tiles_x) {
    const int64_t levels_y = floor_log2(tiles_y) + 1, levels_x = floor_log2(tiles_x) + 1;
    const int64_t level = batch * tiles_y * tiles_x;
    std::vector<float> tiles(levels_y * levels_x * level, -INFINITY);
    for (int64_t b = 0; b < batch; ++b)
        for (int64_t y = 0; y < ny; ++y)
            for (int64_t x = 0; x < nx; ++x) {
                float& tile = tiles[(b * tiles_y + y / TILE) * tiles_x + x / TILE];
                tile = std::max(tile, nearer * disp[(b * ny + y) * nx + x]);
            }
    for (int64_t j = 0; j < levels_y; ++j)
        for (int64_t i = j ? 0 : 1; i < levels_x; ++i) {  // from the level below in y (else in x): two runs of half
            const float* from = tiles.data() + (j ? (j - 1) * levels_x + i : i - 1) * level;
            const int64_t step = j ? (int64_t{1} << (j - 1)) * tiles_x : int64_t{1} << (i - 1);
            float* to = tiles.data() + (j * levels_x + i) * level;
            for (int64_t b = 0; b < batch; ++b)
                for (int64_t y = 0; y < tiles_y; ++y)
                    for (int64_t x = 0; x < tiles_x; ++x) {
                        const int64_t at = (b * tiles_y + y) * tiles_x + x;
                        const bool inside = j ? y + (int64_t{1} << (j - 1)) < tiles_y : x + step < tiles_x;
                        to[at] = inside ? std::max(from[at], from[at + step]) : from[at];
                    }
        }
    return tiles;
}

inline float to_y(const March& s, float u) { return s.has_y ? (s.ya * u + s.yb) / (s.yc * u + s.yd) : u; }

// v clamped to [0, hi]; NaN (a ray through the pole of a degenerate y-disparity) to 0, so that no read strays
inline float clamp(float v, float hi) { return v > 0.0f ? (v < hi ? v : hi) : 0.0f; }

// RAYS rays of a row, one per lane: the taps' positions and weights, and the seeded rays' clamps and y positions
// (seeded8: a Floats is an __m256 there). 8 in the AVX2 and AVX-512 builds' ymm registers, 4 in the scalar
// build's SSE2 ones. GCC/clang vector types are element-wise, each lane rounded as the scalar operation rounds it,
// and no ray's operations depend on the others': every build gives the same bits.
#ifdef __AVX2__
constexpr int RAYS = 8;
#else
constexpr int RAYS = 4;
#endif
typedef float Floats __attribute__((vector_size(4 * RAYS)));
typedef int32_t Ints __attribute__((vector_size(4 * RAYS)));  // also a lane mask: -1 true, 0 false

inline Floats select(Ints mask, Floats yes, Floats no) { return (Floats)((mask & (Ints)yes) | (~mask & (Ints)no)); }

// n ≤ RAYS values from `from`, the lanes beyond them 0 (a whole block in one load).
template <typename V, typename T>
inline V load_rays(const T* from, int n) {
    V v = {};
    if (n == RAYS)
        std::memcpy(&v, from, sizeof v);
    else
        std::memcpy(&v, from, sizeof(T) * n);
    return v;
}

inline void store_rays(float* to, Floats v, int n) {
    if (n == RAYS)
        std::memcpy(to, &v, sizeof v);
    else
        std::memcpy(to, &v, sizeof(float) * n);
}

// clamp() per lane: v clamped to [0, hi], NaN to 0.
inline Floats clamp(Floats v, float hi) { return select(v > 0.0f, select(v < hi, v, Floats{} + hi), Floats{}); }

// std::min(v, hi) per lane.
inline Floats minimum(Floats v, float hi) { return select(hi < v, Floats{} + hi, v); }

// floor(v) of v in [0, 2²⁴) (truncation), as a float and as an index.
inline Ints floor_index(Floats v) { return __builtin_convertvector(v, Ints); }
inline Floats floor_nonnegative(Floats v) { return __builtin_convertvector(floor_index(v), Floats); }

inline Floats to_y(const March& s, Floats u) { return s.has_y ? (s.ya * u + s.yb) / (s.yc * u + s.yd) : u; }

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
    const int64_t i = floor_log2(xb - xa + 1), j = floor_log2(yb - ya + 1);  // runs of 2^j × 2^i blocks
    const float* runs = s.tiles + ((j * s.levels_x + i) * s.batch + b) * s.tiles_y * s.tiles_x;
    const int64_t xc = xb + 1 - (int64_t{1} << i), yc = yb + 1 - (int64_t{1} << j);  // the last runs' first blocks
    return std::max(std::max(runs[ya * s.tiles_x + xa], runs[ya * s.tiles_x + xc]),
                    std::max(runs[yc * s.tiles_x + xa], runs[yc * s.tiles_x + xc]));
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

// Whether the line h = p + q·u of one axis (of the y-disparity where `y`) stays in [0, last] between the map's ends.
bool stays(const Surface& s, int64_t b, float p, float q, float last, bool y) {
    for (const float end : {s.nearest[b], s.farthest[b]}) {
        const float h = p + q * (y ? to_y(s, end) : end);
        if (!(h >= 0 && h <= last)) return false;
    }
    return true;
}

// Whether the ray h = p + q·u stays on the view between the map's ends (else it meets the map's edge continued).
bool on_view(const Surface& s, int64_t b, float px, float qx, float py, float qy) {
    return stays(s, b, px, qx, static_cast<float>(s.nx - 1), false) &&
           stays(s, b, py, qy, static_cast<float>(s.ny - 1), true);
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


// The rays of one row that the march found a surface for (their columns and steps [lo, hi], up to a row's), to
// settle eight at a time once the row's march is done.
struct Found {
    std::vector<int64_t> column;
    std::vector<float> lo, hi;
    explicit Found(int64_t cols) : column(cols), lo(cols), hi(cols) {}
};

#if defined(__AVX2__)
// Eight rays of one row at a time (AVX2, also on the AVX-512 path): the functions above lane by lane, each operation
// the scalar one in float32 (-ffp-contract=off: no fused multiply-add), so every lane is the scalar code's bit for
// bit. The clamps and the y positions are the Floats helpers' (clamp, to_y: an __m256 is a Floats here); the map's
// reads go lane by lane (no hardware gathers: see fused.cpp's load8).

// Eight lanes' quads (four floats each) as four vectors: element c of every lane's quad in vector c.
inline void transpose_quads(const __m128* quad, __m256* element) {
    __m256 t[4];
    for (int k = 0; k < 4; ++k) t[k] = _mm256_insertf128_ps(_mm256_castps128_ps256(quad[k]), quad[k + 4], 1);
    const __m256 lo01 = _mm256_unpacklo_ps(t[0], t[1]), hi01 = _mm256_unpackhi_ps(t[0], t[1]);
    const __m256 lo23 = _mm256_unpacklo_ps(t[2], t[3]), hi23 = _mm256_unpackhi_ps(t[2], t[3]);
    element[0] = _mm256_shuffle_ps(lo01, lo23, 0x44), element[1] = _mm256_shuffle_ps(lo01, lo23, 0xee);
    element[2] = _mm256_shuffle_ps(hi01, hi23, 0x44), element[3] = _mm256_shuffle_ps(hi01, hi23, 0xee);
}

// What the map has around eight rays' points of disparity u (px, qx; py, qy: the row's), clamped to the view: each
// lane's four hogels of a bilinear read and their edge flags, in two loads of its hogel's entry of SmoothCorners, and
// where in them the point lies.
struct Around8 {
    __m256 c[4], e[4];  // top left, top right, bottom left, bottom right: values and edge flags
    __m256 fx, fy;      // the position's fractions past the top left hogel
    __m256 up_x, up_y;  // lanes whose nearest hogel is right of (below) the top left one
    __m256i base;       // each lane's top left hogel, y0·nx + x0: the entry c and e were loaded from

    Around8(const Surface& s, const float* corners, __m256 px, __m256 qx, float py, float qy, __m256 u) {
        base = locate(s, px, qx, py, qy, u);
        load(corners);
    }

    // The same at the rays' points of disparity u, the entries loaded again only where some lane's top left hogel
    // changed (the values depend on that alone): a fixed-point step from a seed the map has moves the rays a small
    // part of a hogel, and on antinous 98% of such steps of eight rays read the hogels their seed's check read.
    void move(const Surface& s, const float* corners, __m256 px, __m256 qx, float py, float qy, __m256 u) {
        const __m256i to = locate(s, px, qx, py, qy, u);
        if (_mm256_movemask_epi8(_mm256_cmpeq_epi32(to, base)) != -1) {
            base = to;
            load(corners);
        }
    }

    // of the four: the nearest hogel's (read_nearest: ties to even)
    __m256 nearest(const __m256* v) const {
        return _mm256_blendv_ps(_mm256_blendv_ps(v[0], v[1], up_x), _mm256_blendv_ps(v[2], v[3], up_x), up_y);
    }

    // smooth: U read bilinearly, at the nearest hogel across an occluding edge
    __m256 smooth() const {
        const __m256 one = _mm256_set1_ps(1.0f), gx = _mm256_sub_ps(one, fx), gy = _mm256_sub_ps(one, fy);
        const __m256 top = _mm256_add_ps(_mm256_mul_ps(c[0], gx), _mm256_mul_ps(c[1], fx));
        const __m256 bottom = _mm256_add_ps(_mm256_mul_ps(c[2], gx), _mm256_mul_ps(c[3], fx));
        const __m256 bilinear = _mm256_add_ps(_mm256_mul_ps(top, gy), _mm256_mul_ps(bottom, fy));
        return _mm256_blendv_ps(bilinear, nearest(c), nearest(e));
    }

  private:
    // The points' fractions and nearest hogels (fx, fy, up_x, up_y), and their top left hogels (returned).
    __m256i locate(const Surface& s, __m256 px, __m256 qx, float py, float qy, __m256 u) {
        constexpr int even = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
        const __m256 hx = _mm256_add_ps(px, _mm256_mul_ps(qx, u));
        const __m256 hy = _mm256_add_ps(_mm256_set1_ps(py), _mm256_mul_ps(_mm256_set1_ps(qy), to_y(s, u)));
        const __m256 x = clamp(hx, static_cast<float>(s.nx - 1)), y = clamp(hy, static_cast<float>(s.ny - 1));
        const __m256 x0 = _mm256_floor_ps(x), y0 = _mm256_floor_ps(y);
        // the nearest hogel is (x0 + 1, ·) where x rounds up (then x0 + 1 ≤ nx − 1: it is the corner's own), as y
        up_x = _mm256_cmp_ps(_mm256_round_ps(x, even), x0, _CMP_GT_OQ);
        up_y = _mm256_cmp_ps(_mm256_round_ps(y, even), y0, _CMP_GT_OQ);
        fx = _mm256_sub_ps(x, x0), fy = _mm256_sub_ps(y, y0);
        return _mm256_add_epi32(
            _mm256_mullo_epi32(_mm256_cvttps_epi32(y0), _mm256_set1_epi32(static_cast<int32_t>(s.nx))),
            _mm256_cvttps_epi32(x0));
    }

    // c and e from each lane's entry at `base`
    void load(const float* corners) {
        alignas(32) int32_t at[8];
        _mm256_store_si256(reinterpret_cast<__m256i*>(at), base);
        __m128 quad[8], flag[8];
        for (int k = 0; k < 8; ++k) {
            const float* entry = corners + 8 * static_cast<int64_t>(at[k]);
            quad[k] = _mm_load_ps(entry), flag[k] = _mm_load_ps(entry + 4);
        }
        transpose_quads(quad, c);
        transpose_quads(flag, e);
    }
};

// settle for eight rays (px, qx; py, qy: the row's): the fixed point from lo, in the lanes of `held` while it stays
// within the tolerance of the step [lo, hi] (the other lanes stay at lo); `held` then the lanes whose every step
// stayed. `at`: the map around the rays' points of some disparity near lo, loaded already; it follows the steps.
// `at_lo`: it is located at lo itself (the first step's position: not located again).
inline __m256 settle8(const Surface& s, const float* corners, __m256 px, __m256 qx, float py, float qy, __m256 lo,
                      __m256 hi, __m256& held, Around8& at, bool at_lo) {
    const __m256 nearer = _mm256_set1_ps(s.nearer), below = _mm256_set1_ps(-s.tolerance);
    __m256 u = lo;
    for (int64_t step = 0; step < s.steps && _mm256_movemask_ps(held); ++step) {
        if (step || !at_lo) at.move(s, corners, px, qx, py, qy, u);
        const __m256 ahead = at.smooth();
        const __m256 in = _mm256_and_ps(
            _mm256_cmp_ps(_mm256_mul_ps(nearer, _mm256_sub_ps(ahead, lo)), below, _CMP_GE_OQ),
            _mm256_cmp_ps(_mm256_mul_ps(nearer, _mm256_sub_ps(hi, ahead)), below, _CMP_GE_OQ));
        held = _mm256_and_ps(held, in);
        u = _mm256_blendv_ps(u, ahead, held);
    }
    return u;
}

// seeded_surface's seed, check and fixed point for the eight rays (px, qx; py, qy: the row's, `row_on_view`: whether
// the row stays on the view along y between the map's ends) from the seeds w: the settled disparities, and in
// `held` the lanes whose seed holds (the others are marched by the caller). The seed's check reads the map at the
// seed's nearest hogel, one of the four around it, and the fixed point starts from the hogels loaded for it: at the
// same position where every lane finds its seed there (value = seed, as on smooth surfaces: 83% of the blocks on
// antinous).
inline __m256 seeded8(const Surface& s, int64_t b, __m256 px, __m256 qx, float py, float qy, bool row_on_view,
                      __m256 w, __m256& held) {
    const float* corners = s.corners + 8 * b * s.ny * s.nx;
    const __m256 sign = _mm256_set1_ps(-0.0f), infinite = _mm256_set1_ps(INFINITY);
    const __m256 zero = _mm256_setzero_ps(), last_x = _mm256_set1_ps(static_cast<float>(s.nx - 1));
    __m256 ok = row_on_view ? _mm256_cmp_ps(_mm256_andnot_ps(sign, w), infinite, _CMP_LT_OQ) : zero;  // isfinite
    for (const float end : {s.nearest[b], s.farthest[b]}) {  // on_view along x
        const __m256 hx = _mm256_add_ps(px, _mm256_mul_ps(qx, _mm256_set1_ps(end)));
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(hx, zero, _CMP_GE_OQ));
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(hx, last_x, _CMP_LE_OQ));
    }
    if (!_mm256_movemask_ps(ok)) {  // no lane's seed can hold (a row or columns off the view, no seeds): all marched
        held = ok;
        return zero;
    }
    const __m256 seed = _mm256_mul_ps(_mm256_set1_ps(s.nearer), w);
    Around8 at(s, corners, px, qx, py, qy, seed);
    const __m256 value = at.nearest(at.c);
    ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_andnot_ps(sign, _mm256_sub_ps(value, seed)),
                                         _mm256_set1_ps(s.tolerance), _CMP_LE_OQ));
    held = ok;
    const bool value_is_seed = _mm256_movemask_ps(_mm256_castsi256_ps(
        _mm256_cmpeq_epi32(_mm256_castps_si256(value), _mm256_castps_si256(seed)))) == 0xff;  // (bit for bit)
    return settle8(s, corners, px, qx, py, qy, value, value, held, at, value_is_seed);
}

// settle of the first n rays of `found` (px, qx: the row's columns; py, qy: the row's), into out at their columns,
// eight at a time (the last group's spare lanes repeat its last ray).
void settle_found(const Surface& s, int64_t b, const float* px, const float* qx, float py, float qy,
                  const Found& found, int64_t n, float* out) {
    const float* corners = s.corners + 8 * b * s.ny * s.nx;
    for (int64_t i = 0; i < n; i += 8) {
        alignas(32) float lane_px[8], lane_qx[8], lo[8], hi[8], u[8];
        for (int l = 0; l < 8; ++l) {
            const int64_t at = std::min<int64_t>(i + l, n - 1), k = found.column[at];
            lane_px[l] = px[k], lane_qx[l] = qx[k], lo[l] = found.lo[at], hi[l] = found.hi[at];
        }
        const __m256 x = _mm256_load_ps(lane_px), slope = _mm256_load_ps(lane_qx), from = _mm256_load_ps(lo);
        __m256 held = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
        Around8 at(s, corners, x, slope, py, qy, from);
        _mm256_store_ps(u, settle8(s, corners, x, slope, py, qy, from, _mm256_load_ps(hi), held, at, true));
        for (int l = 0; l < 8 && i + l < n; ++l) out[found.column[i + l]] = u[l];
    }
}
#endif

#if defined(__AVX2__)
constexpr bool VECTOR_SEEDS = true;  // seeded_row's rays eight at a time (seeded8), reading the maps' corners
#else
constexpr bool VECTOR_SEEDS = false;
#endif

// One row of rays (px, qx: its columns; py, qy: the row's) from the seeds w, into out: seeded_surface of each;
// where the CPU has AVX2, eight at a time, and the rays whose seeds fail marched one by one, then those that meet a
// surface settled eight at a time (`found`: room for a row).
void seeded_row(const Surface& s, int64_t b, const float* px, const float* qx, float py, float qy, const float* w,
                int64_t cols, float* out, Found& found) {
    int64_t k = 0;
#if defined(__AVX2__)
    const bool row_on_view = stays(s, b, py, qy, static_cast<float>(s.ny - 1), true);
    int64_t n = 0;
    if (s.ny * s.nx <= INT32_MAX)  // (the lanes index the map in 32 bits)
        for (; k + 8 <= cols; k += 8) {
            __m256 held;
            const __m256 u = seeded8(s, b, _mm256_loadu_ps(px + k), _mm256_loadu_ps(qx + k), py, qy, row_on_view,
                                     _mm256_loadu_ps(w + k), held);
            _mm256_storeu_ps(out + k, u);
            for (int mask = ~_mm256_movemask_ps(held) & 0xff; mask; mask &= mask - 1) {
                const int64_t at = k + __builtin_ctz(mask);
                const Bracket m = march(s, b, px[at], qx[at], py, qy);
                if (m.found)
                    found.column[n] = at, found.lo[n] = m.lo, found.hi[n] = m.hi, ++n;
                else
                    out[at] = m.hidden;
            }
        }
    settle_found(s, b, px, qx, py, qy, found, n, out);
#else
    (void)found;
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
        const __m256 zero = _mm256_setzero_ps(), right = _mm256_set1_ps(last_x), bottom = _mm256_set1_ps(last_y);
        const __m256i width = _mm256_set1_epi32(static_cast<int32_t>(hogels_x)), none = _mm256_set1_epi32(-1);
        // eight points at a time, each lane put's operations: the hogel index (−1 outside) and the value in vectors
        for (; hogels_y * hogels_x <= INT32_MAX && x + 8 <= s.nx; x += 8) {
            const __m256 u = _mm256_loadu_ps(row + x), u_y = to_y(s, u);
            const __m256 hx = _mm256_add_ps(_mm256_set1_ps(static_cast<float>(x)), lanes);  // (exact below 2^24)
            const __m256 ix = hogel_of8(hx, cx, u), iy = hogel_of8(hy, cy, u_y);
            const __m256 inside = _mm256_and_ps(
                _mm256_and_ps(_mm256_cmp_ps(ix, zero, _CMP_GE_OQ), _mm256_cmp_ps(ix, right, _CMP_LE_OQ)),
                _mm256_and_ps(_mm256_cmp_ps(iy, zero, _CMP_GE_OQ), _mm256_cmp_ps(iy, bottom, _CMP_LE_OQ)));
            const __m256i index = _mm256_add_epi32(_mm256_mullo_epi32(_mm256_cvttps_epi32(iy), width),
                                                   _mm256_cvttps_epi32(ix));
            alignas(32) int32_t at[8];
            alignas(32) float value[8];
            _mm256_store_si256(reinterpret_cast<__m256i*>(at),
                               _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(none),
                                                                    _mm256_castsi256_ps(index), inside)));
            _mm256_store_ps(value, _mm256_mul_ps(_mm256_set1_ps(s.nearer), u));
            for (int k = 0; k < 8; ++k)
                if (at[k] >= 0) grid[at[k]] = std::max(grid[at[k]], value[k]);
        }
#endif
        for (; x < s.nx; ++x) {
            const float u = row[x], u_y = to_y(s, u);
            put(hogel_of(static_cast<float>(x), cx, u), hogel_of(static_cast<float>(y), cy, u_y), u);
        }
    }
}

// Each hogel's seed from the splat's grid, in place: its 3×3 neighbourhood's nearest where that is nearer by more
// than a jump (a crack: no point, or one from behind the surface), else its own (_splat). The neighbourhood's
// maximum by rows, then by columns, over a ring of three rows' maxima over three columns (`ring`: 3·hogels_x
// floats): a row's seeds are written once the maxima of the row below are taken, when no later maximum reads it.
void seed_grid(float* grid, int64_t hogels_x, int64_t hogels_y, float jump, float* ring) {
    const auto row_maxima = [&](int64_t y) {  // of row y into its ring slot
        const float* at = grid + y * hogels_x;
        float* to = ring + y % 3 * hogels_x;
        for (int64_t x = 0; x < hogels_x; ++x) {
            const float left = x > 0 ? at[x - 1] : -INFINITY, right = x + 1 < hogels_x ? at[x + 1] : -INFINITY;
            to[x] = std::max(std::max(left, at[x]), right);
        }
    };
    row_maxima(0);
    for (int64_t y = 0; y < hogels_y; ++y) {
        if (y + 1 < hogels_y) row_maxima(y + 1);
        const float* up = y > 0 ? ring + (y - 1) % 3 * hogels_x : nullptr;
        const float* mid = ring + y % 3 * hogels_x;
        const float* down = y + 1 < hogels_y ? ring + (y + 1) % 3 * hogels_x : nullptr;
        float* own = grid + y * hogels_x;
        for (int64_t x = 0; x < hogels_x; ++x) {
            const float nearest = std::max(std::max(up ? up[x] : -INFINITY, mid[x]), down ? down[x] : -INFINITY);
            own[x] = nearest - own[x] > jump ? nearest : own[x];
        }
    }
}

// One axis of the rays: their lines h = p + q·u, each (batch, n).
struct Lines {
    const float* p;
    const float* q;
    int64_t n;
};

// `body(blocks)` run by the calling thread and up to threads − 1 threads kept for the process (pool.h: no thread
// started per call), each taking its blocks of items [first, last) from the shared `blocks` (lftorch_pool::Blocks:
// shrinking toward the end, so that the threads finish together) and making its scratch once. A thread the system
// refuses, or one a busy machine schedules late, leaves its blocks to the others. An exception in any block is
// rethrown here once every thread has left (pool.h).
using Blocks = lftorch_pool::Blocks;

template <typename Body>
void parallel(int64_t items, int threads, Body body) {
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>(threads, items));
    Blocks blocks(items, n);
    auto work = [&] { body(blocks); };
    lftorch_pool::run_shared(n - 1, work);
}

// e^x per lane, Cephes' expf (x − n·ln 2 with n = ⌊x·log₂e + ½⌋ in two parts, a degree-5 polynomial, n in the
// exponent bits): within 1 ulp of std::exp on [−87, 0] (every float checked); 0 below −87.3 (where e^x is
// subnormal), inf above 88, NaN for NaN.
// The scalar build uses it too (not std::exp), so that every build gives the same bits.
inline Floats exp_rays(Floats x) {
    const Ints nan = x != x, low = x < -87.33654f, high = x > 88.0f;
    const Floats v = select(nan | low | high, Floats{}, x);  // (the conversions below defined on every lane)
    const Floats t = v * 1.44269504088896341f + 0.5f;
    Floats n = __builtin_convertvector(__builtin_convertvector(t, Ints), Floats);
    n = select(n > t, n - 1.0f, n);  // ⌊t⌋: truncation rounds a negative t up
    Floats r = v - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    Floats p = Floats{} + 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    const Floats y = p * (r * r) + r + 1.0f;
    const Floats scale = (Floats)((__builtin_convertvector(n, Ints) + 127) << 23);  // 2ⁿ
    return select(nan, x, select(low, Floats{}, select(high, Floats{} + INFINITY, y * scale)));
}

// The source and the taps of the way back (_guided's arguments), as depth.py's _Guided lays them out.
struct Guided {
    const float* stack;  // (batch, groups, dirs_y, dirs_x, hogels_y, hogels_x + 3, 4): the light field and its
                         // rays' own surface as channel `channels`, in groups of four channels (zero-padded), each
                         // group's views one after the other, a view's hogels contiguous (channels last), each row
                         // padded with copies of its edge hogels, one before and two after (PADDING): a row's
                         // corners side by side, clamped to the edge as _hogel_taps clamps them
    int64_t channels, hogels_y, hogels_x, dirs_y, dirs_x;
    const float* taps_x;  // (batch, dirs_x, 4): (p0, p1, q0, q1) per source direction
    const float* taps_y;  // (batch, dirs_y, 4)
    const double* j_x;    // (batch, K): the planar source direction of each column
    const double* j_y;    // (batch, R)
    int32_t mode;         // fused._MODES: 0 nearest, 1 bilinear, 2 bicubic (the hogels read; directions bilinear)
    float cubic_a;        // taps.py's CUBIC_A
    const float* planar;    // (batch, channels, R, K): the planar translation, blended in with the weight (may be
                            // `out`'s memory: each ray reads its own values before it writes them)
    const uint8_t* valid_x;  // (batch, K): 1 where the planar translation has data on the column's axis
    const uint8_t* valid_y;  // (batch, R): the row's; a ray has data where both axes do (translation.ray_mask)
    float planar_weight;    // (_PLANAR_WEIGHT): blend = planar_weight where the ray has data, else 0
    float* out;             // (batch, channels, R, K): (sum + blend·planar) / max(weight + blend, 1e-30)
    float* confidence;      // (batch, R, K): min(weight, 1); null where not wanted
    static constexpr int64_t PADDING = 3;                // hogels added to each row of a view (1 before, 2 after)
    int64_t groups() const { return channels / 4 + 1; }  // of four channels each, in `stack`
    int64_t row() const { return (hogels_x + PADDING) * 4; }  // floats per padded row of a view
    int64_t view() const { return hogels_y * row(); }         // floats per view of a group
    int64_t plane() const { return dirs_y * dirs_x * view(); }  // floats per group (the offsets' range)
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

// The blocks of RAYS rays guided_rays takes at once: stage by stage over the taps of both, whose chains are
// independent (a block's alone is a long one of latencies, from its surfaces to its sums: two blocks' overlap is
// what keeps the vector units busy).
constexpr int BLOCKS = 2;

// Where the taps of one axis lie in a sample's stack: per tap, the offset (floats) of its source direction, its
// weight and its source rays' lines (p0, p1, q0, q1) — for every column (b, k) in loads of RAYS columns, padded to
// whole groups of BLOCKS blocks with taps of weight 0 (which no ray reads), or for one row.
template <int TAPS>
struct AxisTaps {
    int64_t cols;                // columns, padded to whole blocks (1 for a row)
    std::vector<int32_t> offset;  // (batch, TAPS, cols): the source direction's index times its stride
    std::vector<float> weight;    // (batch, TAPS, cols)
    std::vector<float> line;      // (batch, TAPS, 4, cols)

    // j: (batch, count) fractional directions; coefficients: (batch, dirs, 4); stride: floats per direction.
    AxisTaps(const double* j, const float* coefficients, int64_t batch, int64_t count, int64_t dirs, int64_t stride,
             int nearest)
        : cols((count + BLOCKS * RAYS - 1) / (BLOCKS * RAYS) * BLOCKS * RAYS), offset(batch * TAPS * cols),
          weight(batch * TAPS * cols),
          line(batch * TAPS * 4 * cols) {
        for (int64_t b = 0; b < batch; ++b)
            for (int64_t k = 0; k < count; ++k) {
                Tap found[2];
                direction_taps(j[b * count + k], dirs, nearest, found);
                for (int t = 0; t < TAPS; ++t) {
                    offset[(b * TAPS + t) * cols + k] = static_cast<int32_t>(found[t].index * stride);
                    weight[(b * TAPS + t) * cols + k] = found[t].weight;
                    for (int c = 0; c < 4; ++c)
                        line[((b * TAPS + t) * 4 + c) * cols + k] = coefficients[(b * dirs + found[t].index) * 4 + c];
                }
            }
    }
};

// The source hogel i = (h − p0 − q0·u) / (p1 + q1·u) of each ray's tap t on one axis, its direction's offset and its
// weight: of the columns k0 … k0 + RAYS − 1 (b, k0), or of one row for every ray (b, row, broadcast).
template <int TAPS>
struct Hogels {
    Floats i[TAPS], weight[TAPS];
    Ints offset[TAPS];
    Hogels() = default;
    Hogels(const AxisTaps<TAPS>& taps, int64_t b, int64_t k0, Floats h, Floats u, bool broadcast) {
        for (int t = 0; t < TAPS; ++t) {
            const int64_t at = (b * TAPS + t) * taps.cols + k0;
            const float* line = taps.line.data() + 4 * (b * TAPS + t) * taps.cols + k0;
            offset[t] = broadcast ? Ints{} + taps.offset[at] : load_rays<Ints>(taps.offset.data() + at, RAYS);
            weight[t] = broadcast ? Floats{} + taps.weight[at] : load_rays<Floats>(taps.weight.data() + at, RAYS);
            Floats c[4];
            for (int q = 0; q < 4; ++q)
                c[q] = broadcast ? Floats{} + line[q * taps.cols] : load_rays<Floats>(line + q * taps.cols, RAYS);
            i[t] = (h - c[0] - c[2] * u) / (c[1] + c[3] * u);
        }
    }
};

// Eight floats: the four channels of two source rays side by side (a row's corners x and x + 1: one load).
typedef float Pair __attribute__((vector_size(32)));

// The pairs at `group + offset[l]` of the RAYS rays, transposed: value[k][l] is float k of ray l's pair (channel
// k % 4 of its corner k / 4). Loads and shuffles only: the same bits in every build.
inline void read_pairs(const float* group, Ints offset, Floats* value) {
#ifdef __AVX2__  // (RAYS 8: an 8 × 8 transpose)
    __m256 r[8], t[8], s[8];
    for (int l = 0; l < 8; ++l) r[l] = _mm256_loadu_ps(group + offset[l]);
    for (int l = 0; l < 8; l += 2)
        t[l] = _mm256_unpacklo_ps(r[l], r[l + 1]), t[l + 1] = _mm256_unpackhi_ps(r[l], r[l + 1]);
    for (int l = 0; l < 8; l += 4) {
        s[l] = _mm256_shuffle_ps(t[l], t[l + 2], 0x44), s[l + 1] = _mm256_shuffle_ps(t[l], t[l + 2], 0xEE);
        s[l + 2] = _mm256_shuffle_ps(t[l + 1], t[l + 3], 0x44), s[l + 3] = _mm256_shuffle_ps(t[l + 1], t[l + 3], 0xEE);
    }
    for (int k = 0; k < 4; ++k) {
        value[k] = (Floats)_mm256_permute2f128_ps(s[k], s[k + 4], 0x20);
        value[k + 4] = (Floats)_mm256_permute2f128_ps(s[k], s[k + 4], 0x31);
    }
#else
    Pair pairs[RAYS];
    for (int l = 0; l < RAYS; ++l) std::memcpy(&pairs[l], group + offset[l], sizeof(Pair));
    for (int k = 0; k < 8; ++k) {
        Floats v = {};
        for (int l = 0; l < RAYS; ++l) v[l] = pairs[l][k];
        value[k] = v;
    }
#endif
}

// The 16 weights of a bicubic tap and the 4 bilinear ones of its inner 2×2 (which read the rays' own surface, and
// the light field across an occluding edge).
constexpr int corner_weights(int corners) { return corners == 16 ? 20 : corners; }
// The rows of corners a tap reads: their first corners' offsets (CORNERS 4: one pair a row; 16: two).
constexpr int rows_read(int corners) { return corners == 16 ? 4 : corners == 4 ? 2 : 1; }

// Where the N taps of RAYS rays read the source: per tap, the offset (floats, in a group of the stack) of the first
// corner of each row it reads and the corners' weights, whether the tap reads at all (inside the source, of a
// direction weight other than 0), its weight (direction times visibility) where it does, and in bicubic whether
// its 4×4 source rays see one surface (else it reads the light field bilinearly).
template <int N, int CORNERS>
struct Reads {
    Ints row[N][rows_read(CORNERS)];
    Floats corner[N][corner_weights(CORNERS)];
    Ints reads[N];
    Floats weight[N];
    Ints one_surface[N];
};

// Keys' cubic weight at distance |t| per lane (taps.py's cubic, the pieces of taps.h).
inline Floats cubic(Floats t, float a) {
    t = select(t < 0.0f, -t, t);
    return select(t <= 1.0f, lftorch_taps::keys_near(t, a),
                  select(t < 2.0f, lftorch_taps::keys_far(t, a), Floats{}));
}

// _sample's corners of the source hogels (sx, sy), inside the hogel range, at the direction offsets (jx, jy): the
// nearest (CORNERS 1), the 2×2 of a bilinear read or the 4×4 of a bicubic one (_hogel_taps: floor + {−1 … 2}
// clamped to the edge, Keys' weights; then the inner 2×2's bilinear weights), in the torch path's order; `row` the
// offset of each row's first corner (its others follow it: the padded rows clamp x; y is clamped here).
template <int CORNERS>
void corners(const Guided& g, Floats sx, Floats sy, Ints jx, Ints jy, Ints* row, Floats* weight) {
    static_assert(CORNERS == 1 || CORNERS == 4 || CORNERS == 16, "nearest, bilinear or bicubic");
    const int32_t stride = static_cast<int32_t>(g.row());
    const float last_y = static_cast<float>(g.hogels_y - 1);
    if constexpr (CORNERS == 1) {
        row[0] = floor_index(sy + 0.5f) * stride + jy + (floor_index(sx + 0.5f) + 1) * 4 + jx;
        weight[0] = Floats{} + 1.0f;
        return;
    }
    const Floats x0 = floor_nonnegative(sx), y0 = floor_nonnegative(sy);
    const Floats fx = sx - x0, fy = sy - y0;
    Floats* linear = weight + (CORNERS == 16 ? 16 : 0);  // the bilinear weights: the corners', or the inner 2×2's
    linear[0] = (1.0f - fx) * (1.0f - fy), linear[1] = fx * (1.0f - fy), linear[2] = (1.0f - fx) * fy;
    linear[3] = fx * fy;
    if constexpr (CORNERS == 4) {
        const Ints left = (floor_index(x0) + 1) * 4 + jx;  // (padded: hogel x at x + 1, and x + 1 after the edge)
        row[0] = floor_index(y0) * stride + jy + left;
        row[1] = floor_index(minimum(y0 + 1.0f, last_y)) * stride + jy + left;
    } else {
        const Ints left = floor_index(x0) * 4 + jx;  // hogel x0 − 1 (padded: x0 − 1 … x0 + 2 clamped to the edge)
        Floats wx[4], wy[4];
        for (int o = 0; o < 4; ++o) {  // offsets −1 … 2 (taps.py's tap_offsets)
            const float at = static_cast<float>(o - 1);
            row[o] = floor_index(clamp(y0 + at, last_y)) * stride + jy + left;
            wx[o] = cubic(fx - at, g.cubic_a), wy[o] = cubic(fy - at, g.cubic_a);
        }
        for (int ty = 0; ty < 4; ++ty)
            for (int tx = 0; tx < 4; ++tx) weight[4 * ty + tx] = wx[tx] * wy[ty];
    }
}

// The source a tap reads in one group of four channels, `value[i]` channel i of each ray, in _sample's order: the
// nearest ray, the bilinear 2×2, or in bicubic the 4×4 where `one_surface` (for the rays whose 4×4 sees one surface,
// `cubic` if any does) and the inner 2×2 bilinearly otherwise; `linear` the bilinear read (the own surface's).
template <int CORNERS>
void tap_values(const float* group, const Ints* row, const Floats* w, Ints one_surface, bool cubic, Floats* value,
                Floats* linear) {
    Floats a[8], c[8];
    if constexpr (CORNERS == 1) {
        read_pairs(group, row[0], a);
        for (int i = 0; i < 4; ++i) linear[i] = value[i] = a[i];
    } else if constexpr (CORNERS == 4) {
        read_pairs(group, row[0], a), read_pairs(group, row[1], c);
        for (int i = 0; i < 4; ++i)
            linear[i] = value[i] = a[i] * w[0] + a[4 + i] * w[1] + c[i] * w[2] + c[4 + i] * w[3];
    } else if (!cubic) {  // the inner 2×2 alone: hogels x0, x0 + 1 of rows y0, y0 + 1
        read_pairs(group, row[1] + 4, a), read_pairs(group, row[2] + 4, c);
        for (int i = 0; i < 4; ++i)
            linear[i] = value[i] = a[i] * w[16] + a[4 + i] * w[17] + c[i] * w[18] + c[4 + i] * w[19];
    } else {
        Floats sum[4] = {};  // (row 0 sets it)
        for (int ty = 0; ty < 4; ++ty) {
            read_pairs(group, row[ty], a), read_pairs(group, row[ty] + 8, c);  // hogels x0 − 1, x0 and x0 + 1, x0 + 2
            for (int i = 0; i < 4; ++i) {
                const Floats first = a[i] * w[4 * ty];
                sum[i] = (ty == 0 ? first : sum[i] + first) + a[4 + i] * w[4 * ty + 1] + c[i] * w[4 * ty + 2] +
                         c[4 + i] * w[4 * ty + 3];
                if (ty == 1) linear[i] = a[4 + i] * w[16] + c[i] * w[17];
                if (ty == 2) linear[i] = linear[i] + a[4 + i] * w[18] + c[i] * w[19];
            }
        }
        for (int i = 0; i < 4; ++i) value[i] = select(one_surface, sum[i], linear[i]);
    }
}

// Per source ray of a group plane (the padded layout's index, offset / 4), 1 where the 4×4 own surfaces a bicubic
// tap at its hogel reads (rows and columns from −1 to 2, clamped to the edge) span at most 2·tolerance: _sample's
// one-surface test, which depends on the tap's hogel and direction alone (NaN: not one surface, as torch.maximum).
// Rows (b, view, y) of [first, last).
void one_surface_rows(const Guided& g, float tolerance, uint8_t* flags, int64_t first, int64_t last) {
    const int64_t rows = g.hogels_y, views = g.dirs_y * g.dirs_x, lane = g.channels % 4;
    for (int64_t item = first; item < last; ++item) {
        const int64_t b = item / (views * rows), v = item / rows % views, y = item % rows;
        const float* own = g.stack + (b * g.groups() + g.groups() - 1) * g.plane() + v * g.view() + lane;
        uint8_t* flag = flags + (b * g.plane() + v * g.view() + y * g.row()) / 4;
        for (int64_t x = 0; x < g.hogels_x; ++x) {
            float high = -INFINITY, low = INFINITY;
            bool nan = false;
            for (int64_t o = -1; o <= 2; ++o) {
                const float* from = own + std::min(std::max(y + o, int64_t{0}), rows - 1) * g.row() + x * 4;
                for (int q = 0; q < 4; ++q) {  // hogels x − 1 … x + 2: padded x … x + 3
                    const float value = from[4 * q];
                    nan |= value != value, high = std::max(high, value), low = std::min(low, value);
                }
            }
            flag[x + 1] = !nan && high - low <= 2 * tolerance;
        }
    }
}

// One thread's scratch for a block of rays: each tap's values, channel by channel, (taps, groups·4) of RAYS rays.
struct Scratch {
    std::vector<Floats> value;
    Scratch(int taps, int64_t groups) : value(taps * groups * 4) {}
};

// The visibility-weighted sums over the direction taps of the rays (b, r, k0 … k0 + n − 1), n ≤ BLOCKS·RAYS, that
// meet the surface at `surface` (b, r, k0), the planar translation blended in: per ray the operations of the torch
// path in its order, BLOCKS blocks of RAYS rays at a time: the positions, the corners, their reads (a row's corners in
// pairs, transposed into channels; the last group's own-surface channel gives the visibility), the weights and the
// sums; in bicubic the taps' one-surface test is a flag of the tap's source ray (`one_surface`, of the call:
// one_surface_rows).
template <int TAPS, int CORNERS>
void guided_rays(const March& s, const Guided& g, const AxisTaps<TAPS>& columns, const AxisTaps<TAPS>& rows,
                 const Lines& x, const Lines& y, const float* surface, const uint8_t* one_surface, int64_t b,
                 int64_t r, int64_t k0, int n, Scratch& scratch) {
    constexpr int T = TAPS * TAPS, E = BLOCKS * T;  // taps of a block; of all (tap e: block e / T, tap e % T)
    const int64_t groups = g.groups(), rays = y.n * x.n, first = b * rays + r * x.n + k0;
    const float* stack = g.stack + b * groups * g.plane();
    const uint8_t* flags = one_surface + b * g.plane() / 4;
    const float last_x = static_cast<float>(g.hogels_x - 1), last_y = static_cast<float>(g.hogels_y - 1);
    const float end_x = g.hogels_x - 0.5f, end_y = g.hogels_y - 0.5f;
    int lanes[BLOCKS];  // each block's rays (0: none, its loads and stores skipped)
    Floats u[BLOCKS];
    Hogels<TAPS> hx[BLOCKS], hy[BLOCKS];
    for (int k = 0; k < BLOCKS; ++k) {
        lanes[k] = std::max(0, std::min(RAYS, n - k * RAYS));
        u[k] = load_rays<Floats>(surface + first + k * RAYS, lanes[k]);
        const Floats u_y = to_y(s, u[k]);
        const Floats h_x = load_rays<Floats>(x.p + b * x.n + k0 + k * RAYS, lanes[k]) +
                           load_rays<Floats>(x.q + b * x.n + k0 + k * RAYS, lanes[k]) * u[k];
        hx[k] = Hogels<TAPS>(columns, b, k0 + k * RAYS, h_x, u[k], false);
        hy[k] = Hogels<TAPS>(rows, b, r, y.p[b * y.n + r] + y.q[b * y.n + r] * u_y, u_y, true);
    }
    // the taps this row reads: a y tap is the row's (broadcast), and one of direction weight 0 (a destination
    // direction on a source one) adds exactly 0 to every ray's sums, so its positions, corners and reads are skipped
    // (a test per tap in loops of constant trips, which keep every array's index a constant)
    bool active[E];
    for (int e = 0; e < E; ++e) active[e] = hy[e / T].weight[e % TAPS][0] != 0.0f;
    Reads<E, CORNERS> at;
    Floats direction_weight[E], miss[E];
    for (int e = 0; e < E; ++e) {
        if (!active[e]) continue;  // (its reads and flags are never read)
        const int k = e / T, tx = e % T / TAPS, ty = e % TAPS;
        const Floats i_x = hx[k].i[tx], i_y = hy[k].i[ty];
        direction_weight[e] = hx[k].weight[tx] * hy[k].weight[ty];
        // a tap outside or of weight 0 adds nothing (the torch path adds 0: the same sums)
        at.reads[e] = (i_x >= -0.5f) & (i_x <= end_x) & (i_y >= -0.5f) & (i_y <= end_y) & (direction_weight[e] != 0.0f);
        corners<CORNERS>(g, clamp(i_x, last_x), clamp(i_y, last_y), hx[k].offset[tx], hy[k].offset[ty], at.row[e],
                         at.corner[e]);
        if constexpr (CORNERS == 16)  // the flag of the tap's hogel (x0, y0): row y0's second corner
            for (int l = 0; l < RAYS; ++l) at.one_surface[e][l] = flags[(at.row[e][1][l] + 4) / 4] ? -1 : 0;
        else
            at.one_surface[e] = Ints{};  // (not read in these modes)
    }
    const int64_t own = g.channels % 4;  // the own surface's channel in the last group
    for (int e = 0; e < E; ++e) {
        if (!active[e]) continue;
        bool cubic = false;  // (whether a ray that reads this tap reads it cubic)
        if constexpr (CORNERS == 16)
            for (int l = 0; l < RAYS; ++l) cubic |= (at.reads[e][l] & at.one_surface[e][l]) != 0;
        Floats linear[4];
        for (int64_t c = 0; c < groups; ++c)
            tap_values<CORNERS>(stack + c * g.plane(), at.row[e], at.corner[e], at.one_surface[e], cubic,
                                scratch.value.data() + (e * groups + c) * 4, linear);
        miss[e] = (linear[own] - u[e / T]) / s.tolerance;
    }
    Floats weight[BLOCKS] = {};
    for (int e = 0; e < E; ++e) {
        if (!active[e]) continue;
        at.weight[e] = select(at.reads[e], direction_weight[e] * exp_rays(-(miss[e] * miss[e])), Floats{});
        weight[e / T] = weight[e / T] + at.weight[e];
    }
    const int64_t out = b * g.channels * rays + r * x.n + k0;
    for (int k = 0; k < BLOCKS; ++k) {
        if (lanes[k] == 0) continue;
        const int64_t at_k = k * RAYS;  // (the block's first column, from k0)
        Ints has_data = {};  // ray_mask: the row's validity and each column's
        if (g.valid_y[b * y.n + r])
            for (int l = 0; l < lanes[k]; ++l) has_data[l] = g.valid_x[b * x.n + k0 + at_k + l] ? -1 : 0;
        const Floats blend = select(has_data, Floats{} + g.planar_weight, Floats{});  // (has_data 0 or 1 times the weight)
        if (g.confidence)  // std::min(weight, 1)
            store_rays(g.confidence + first + at_k, select(1.0f < weight[k], Floats{} + 1.0f, weight[k]), lanes[k]);
        const Floats sum = weight[k] + blend;
        const Floats denominator = select(sum < 1e-30f, Floats{} + 1e-30f, sum);  // std::max(sum, 1e-30)
        // (planar read before out is written: they may be the same memory)
        for (int64_t c = 0; c < g.channels; ++c) {
            Floats total = {};
            for (int t = k * T; t < (k + 1) * T; ++t)  // (a tap that does not read adds nothing)
                if (active[t])
                    total = select(at.reads[t], total + at.weight[t] * scratch.value[t * groups * 4 + c], total);
            const int64_t ray = out + c * rays + at_k;
            store_rays(g.out + ray, (total + blend * load_rays<Floats>(g.planar + ray, lanes[k])) / denominator,
                       lanes[k]);
        }
    }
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

// What smooth reads from each hogel (x, y) of every map, (batch, ny, nx, 8), 32-byte aligned: the four hogels of a
// bilinear read from there, (x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1), clamped to the view as read_bilinear
// reads them, then whether each is on an occluding edge (all bits set, else 0).
struct SmoothCorners {
    std::unique_ptr<float[]> data;  // (not zeroed first: every element is written)
    float* aligned;
    SmoothCorners(const float* disp, const uint8_t* edge, int64_t batch, int64_t ny, int64_t nx, int threads)
        : data(new float[8 * batch * ny * nx + 8]) {
        aligned = data.get() + (8 - reinterpret_cast<uintptr_t>(data.get()) / sizeof(float) % 8) % 8;
        float on;
        const uint32_t bits = 0xffffffffu;
        std::memcpy(&on, &bits, sizeof on);
        parallel(batch * ny, threads, [&](Blocks& blocks) {  // rows (b, y)
            for (int64_t first, last; blocks.take(first, last);)
            for (int64_t item = first; item < last; ++item) {
                const int64_t row = item * nx, next = (item / ny * ny + std::min(item % ny + 1, ny - 1)) * nx;
                float* to = aligned + 8 * row;
                for (int64_t x = 0; x < nx; ++x) {
                    const int64_t at[4] = {row + x, row + std::min(x + 1, nx - 1), next + x,
                                           next + std::min(x + 1, nx - 1)};
                    for (int k = 0; k < 4; ++k)
                        to[8 * x + k] = disp[at[k]], to[8 * x + 4 + k] = edge[at[k]] ? on : 0.0f;
                }
            }
        });
    }
};

// The march's shares and the tiles' nearest disparities of one call, the maps' smooth corners where `corners`
// (what the seeded rays read eight at a time), and the Surface that reads them (not copied: it points into its own
// vectors).
struct Marched {
    int64_t tiles_y, tiles_x;
    std::vector<float> shares, tiles;
    SmoothCorners corners;
    Surface s;
    Marched(const March& m, bool with_corners, int threads)
        : tiles_y((m.ny + TILE - 1) / TILE), tiles_x((m.nx + TILE - 1) / TILE), shares(march_shares(m.count)),
          tiles(tile_maxima(m.disp, m.batch, m.ny, m.nx, m.nearer, tiles_y, tiles_x)),
          corners(m.disp, m.edge, with_corners ? m.batch : 0, m.ny, m.nx, threads),
          s{m, shares.data(), tiles.data(), tiles_y, tiles_x, floor_log2(tiles_x) + 1, corners.aligned} {}
    Marched(const Marched&) = delete;
};

// One call of lftorch_depth_surface, as depth.py's _SurfaceCall lays it out (one struct, not two dozen positional
// arguments, so that a swapped argument cannot pass silently; `size` catches a Python side out of step with this).
struct SurfaceCall {
    int64_t size;  // sizeof(SurfaceCall) as the caller laid it out
    Rays rays;
    int64_t dirs_x, dirs_y;  // > 0: the rays are whole directions, column h·dirs_x + a and row h·dirs_y + a, each
                             // seeded by the splat; 0: every ray marched
    float* out;              // (batch, rows, cols), rows contiguous; sample b's at out + b·out_batch
    int64_t out_batch;
    int32_t threads;
};

// How many rows of directions (a_y) run_seeded splats at a time: the fewest whose directions share out evenly among
// the threads (at most all of them), so that no thread waits long at the end of a group's splats.
int64_t seed_group(int64_t dirs_y, int64_t dirs_x, int threads) {
    const int64_t n = std::max(threads, 1);
    int64_t group = 1;
    while (group < dirs_y && group * dirs_x % n != 0) ++group;
    return group;
}

// The rays of every direction (b, a_y, a_x) seeded by that direction's splat, a group of direction rows a_y at a
// time: first the group's directions splatted and seeded (one direction per item, into `seeds`, direction-major),
// then each row of rays of the group, its seeds gathered into one contiguous row and the row written once.
void run_seeded(const SurfaceCall& c, const Surface& s) {
    const Rays& r = c.rays;
    const int64_t hogels_x = r.cols / c.dirs_x, hogels_y = r.rows / c.dirs_y, hogels = hogels_x * hogels_y;
    const int64_t group = seed_group(c.dirs_y, c.dirs_x, c.threads);
    std::vector<float> seeds(group * c.dirs_x * hogels);
    for (int64_t b = 0; b < r.march.batch; ++b)
        for (int64_t a0 = 0; a0 < c.dirs_y; a0 += group) {
            const int64_t rows = std::min(group, c.dirs_y - a0);  // direction rows a0 … a0 + rows − 1
            parallel(rows * c.dirs_x, c.threads, [&](Blocks& blocks) {
                std::vector<float> ring(3 * hogels_x);
                for (int64_t first, last; blocks.take(first, last);)
                for (int64_t item = first; item < last; ++item) {
                    float cx[4], cy[4];
                    hogel_affine(r.px + b * r.cols, r.qx + b * r.cols, hogels_x, c.dirs_x, item % c.dirs_x, cx);
                    hogel_affine(r.py + b * r.rows, r.qy + b * r.rows, hogels_y, c.dirs_y, a0 + item / c.dirs_x, cy);
                    float* grid = seeds.data() + item * hogels;
                    splat(s, b, cx, cy, hogels_x, hogels_y, grid);
                    seed_grid(grid, hogels_x, hogels_y, 2 * s.tolerance, ring.data());
                }
            });
            parallel(rows * hogels_y, c.threads, [&](Blocks& blocks) {
                std::vector<float> w(r.cols);
                Found found(VECTOR_SEEDS ? r.cols : 0);
                for (int64_t first, last; blocks.take(first, last);)
                for (int64_t item = first; item < last; ++item) {
                    const int64_t y = item / rows, a_y = a0 + item % rows, row = y * c.dirs_y + a_y;
                    for (int64_t a_x = 0; a_x < c.dirs_x; ++a_x) {
                        const float* from = seeds.data() + ((a_y - a0) * c.dirs_x + a_x) * hogels + y * hogels_x;
                        for (int64_t x = 0; x < hogels_x; ++x) w[x * c.dirs_x + a_x] = from[x];
                    }
                    seeded_row(s, b, r.px + b * r.cols, r.qx + b * r.cols, r.py[b * r.rows + row],
                               r.qy[b * r.rows + row], w.data(), r.cols, c.out + b * c.out_batch + row * r.cols,
                               found);
                }
            });
        }
}

void run_surface(const SurfaceCall& c) {
    const Rays& r = c.rays;
    const Marched m(r.march, c.dirs_x > 0 && VECTOR_SEEDS, c.threads);
    if (c.dirs_x > 0) return run_seeded(c, m.s);
    parallel(r.march.batch * r.rows, c.threads, [&](Blocks& blocks) {
        for (int64_t first, last; blocks.take(first, last);)
        for (int64_t item = first; item < last; ++item) {
            const int64_t b = item / r.rows, row = item % r.rows;
            for (int64_t k = 0; k < r.cols; ++k)
                c.out[b * c.out_batch + row * r.cols + k] = surface(m.s, b, r.px[b * r.cols + k], r.qx[b * r.cols + k],
                                                   r.py[b * r.rows + row], r.qy[b * r.rows + row]);
        }
    });
}

// One call of lftorch_depth_guided, as depth.py's _GuidedCall lays it out (the rays' march gives the visibility
// tolerance and the y-disparity; their surfaces are given).
struct GuidedCall {
    int64_t size;  // sizeof(GuidedCall) as the caller laid it out
    Rays rays;
    const float* surface;  // (batch, rows, cols): the disparity of the surface each ray meets (lftorch_depth_surface)
    Guided guided;
    int32_t threads;
};

// The rays of every row, block by block, TAPS direction taps per axis, CORNERS source rays per tap (in bicubic,
// the source rays' one-surface flags first).
template <int TAPS, int CORNERS>
void guided_rows(const GuidedCall& c) {
    const Rays& r = c.rays;
    const Guided& g = c.guided;
    const Lines x{r.px, r.qx, r.cols}, y{r.py, r.qy, r.rows};
    const int64_t batch = r.march.batch;
    const int nearest = g.mode == 0;
    const AxisTaps<TAPS> columns(g.j_x, g.taps_x, batch, r.cols, g.dirs_x, g.view(), nearest);
    const AxisTaps<TAPS> rows(g.j_y, g.taps_y, batch, r.rows, g.dirs_y, g.dirs_x * g.view(), nearest);
    std::vector<uint8_t> one_surface(CORNERS == 16 ? batch * g.plane() / 4 : 0);
    if (CORNERS == 16)
        parallel(batch * g.dirs_y * g.dirs_x * g.hogels_y, c.threads, [&](Blocks& blocks) {
            for (int64_t first, last; blocks.take(first, last);)
                one_surface_rows(g, r.march.tolerance, one_surface.data(), first, last);
        });
    parallel(batch * r.rows, c.threads, [&](Blocks& blocks) {
        Scratch scratch(BLOCKS * TAPS * TAPS, g.groups());
        for (int64_t first, last; blocks.take(first, last);)
        for (int64_t item = first; item < last; ++item) {
            const int64_t b = item / r.rows, row = item % r.rows;
            for (int64_t k0 = 0; k0 < r.cols; k0 += BLOCKS * RAYS) {
                const int n = static_cast<int>(std::min<int64_t>(BLOCKS * RAYS, r.cols - k0));
                guided_rays<TAPS, CORNERS>(r.march, g, columns, rows, x, y, c.surface, one_surface.data(), b, row,
                                           k0, n, scratch);
            }
        }
    });
}

void run_guided(const GuidedCall& c) {
    if (c.guided.mode == 0)
        guided_rows<1, 1>(c);
    else if (c.guided.mode == 1)
        guided_rows<2, 4>(c);
    else
        guided_rows<2, 16>(c);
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
        (g.dirs_x < 1 || g.dirs_y < 1 || g.hogels_x < 1 || g.hogels_y < 1 || g.plane() > INT32_MAX ||
         g.mode < 0 || g.mode > 2))
        return 1;
    return guarded(run_guided, call, message, message_size);
}

}  // extern "C"
