// The fused kernel's tables (lftorch/kernels/fused.py, FusedTables) from the sampling positions of both axes.
//
// The rules are those of lftorch/kernels/taps.py (axis_taps), step for step and in the same float64 arithmetic,
// so that the tables are the ones the numpy formulation gives (tests/test_kernels.py compares them). Their
// constants (the slack, Keys' a, the taps per mode) are not written here: every call brings taps.py's in its Rules.
//   - a position (i, j) has data inside the band [-0.5, n-0.5] x [-0.5, a-0.5] (slack BAND_SLACK), and is
//     clamped into [0, n-1] x [0, a-1] there;
//   - nearest: floor(k + 0.5) (ties up); bilinear, bicubic: a position within BAND_SLACK of a sample is that
//     sample, then the 2 or 4 taps of each 1D index (clamped to the axis), Keys' cubic with a = -0.75;
//   - an integral-image line is hogel·a + direction; a 2D tap's weight is the product of its 1D weights, 0
//     where the ray has no data.
// Then (the numpy formulation is tests/reference.py's fused_tables): the row taps with a non-zero weight as compressed rows;
// per sample the runs of needed source columns (closer than `gap` merged), and each output column's non-zero
// taps as buffer positions, padded to the most any column has with weight 0 on the sample's zero slot.
//
// Built and loaded like fused.cpp (build.py); one thread: the tables are small next to the light field.

// The arithmetic must be numpy's: no fused multiply-adds, which round once where numpy rounds twice (a cubic
// weight near |t| = 2 is a difference of nearly equal terms, and would change in its last 16 bits).
#if defined(__clang__)
#pragma clang fp contract(off)
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#include "c_abi.h"
#include "taps.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <new>
#include <utility>
#include <vector>

namespace {

// The interpolation rules' constants, from taps.py (fused.py's _Rules): the one definition.
struct Rules {
    double band_slack;        // BAND_SLACK
    double cubic_a;           // CUBIC_A
    int64_t taps_per_axis[3];  // TAPS_PER_AXIS of nearest, bilinear, bicubic
};

struct AxisTaps {  // the 2D taps of every position of one axis, (B, L, T) row-major, as axis_taps returns them
    int64_t taps = 0;
    std::vector<int32_t> line;
    std::vector<double> weight;
};

// taps.py's in_band: a ray (i, j) has data where both its hogel and its direction lie in their bands.
inline bool in_band(double i, double j, int64_t n, int64_t a, double slack) {
    return lftorch_taps::in_band(i, n, slack) && lftorch_taps::in_band(j, a, slack);
}

using lftorch_taps::clamp;

// taps.py's _taps_1d with the rules' constants (lftorch_taps::taps_1d).
inline void taps_1d(double k, int64_t size, int mode, const Rules& rules, int64_t* index, double* weight) {
    lftorch_taps::taps_1d(k, size, mode, rules.taps_per_axis[mode], rules.band_slack, rules.cubic_a, index, weight);
}

AxisTaps axis_taps(const double* i, const double* j, int64_t positions, int64_t n, int64_t a, int mode,
                   const Rules& rules, uint8_t* valid) {
    const int64_t per = rules.taps_per_axis[mode];
    AxisTaps out;
    out.taps = per * per;
    out.line.assign(positions * out.taps, 0);
    out.weight.assign(positions * out.taps, 0.0);
    int64_t ii[4], jj[4];
    double wi[4], wj[4];
    for (int64_t p = 0; p < positions; ++p) {
        valid[p] = in_band(i[p], j[p], n, a, rules.band_slack);
        if (!valid[p]) continue;  // weights stay 0 (NaN positions among them)
        taps_1d(clamp(i[p], n), n, mode, rules, ii, wi);
        taps_1d(clamp(j[p], a), a, mode, rules, jj, wj);
        for (int64_t u = 0; u < per; ++u)
            for (int64_t v = 0; v < per; ++v) {
                out.line[p * out.taps + u * per + v] = static_cast<int32_t>(ii[u] * a + jj[v]);
                out.weight[p * out.taps + u * per + v] = wi[u] * wj[v];
            }
    }
    return out;
}

// Antialiasing (translate's antialias=k): each output position (hogel m, direction d) is the mean of the k×k
// sub-rays (m·k + s, d·k + t) of the fine positions with data. Its taps are theirs, each weight divided by how many
// of them have data, with the taps of one line merged: the distinct lines in ascending order, each weight the sum
// of that line's taps in their order (s, t, tap) — neighbouring sub-rays share most lines, and every tap left is
// a row the kernel sums or a gather it makes. The position has data if any sub-ray has. As the sub-rays' validity is a
// product of the two axes', the mean over all k⁴ sub-rays of an output sample is the product of the two axes'
// means: translate(..., antialias=k) in one sampling, with no k²-times larger output to pool.
AxisTaps merge_subrays(const AxisTaps& fine, const uint8_t* fine_valid, int64_t batch, int64_t hogels,
                       int64_t directions, int64_t k, uint8_t* valid) {
    AxisTaps out;
    out.taps = k * k * fine.taps;
    const int64_t positions = batch * hogels * directions;
    out.line.assign(positions * out.taps, 0);
    out.weight.assign(positions * out.taps, 0.0);
    std::vector<std::pair<int32_t, double>> taps;  // one position's (line, weight), before merging
    for (int64_t p = 0; p < positions; ++p) {
        const int64_t d = p % directions, m = (p / directions) % hogels, b = p / (directions * hogels);
        auto sub = [&](int64_t s, int64_t t) { return ((b * hogels + m) * k + s) * (directions * k) + d * k + t; };
        int64_t count = 0;
        for (int64_t s = 0; s < k; ++s)
            for (int64_t t = 0; t < k; ++t) count += fine_valid[sub(s, t)];
        valid[p] = count > 0;
        if (!count) continue;
        taps.clear();
        for (int64_t s = 0; s < k; ++s)
            for (int64_t t = 0; t < k; ++t)
                for (int64_t u = 0; u < fine.taps; ++u) {
                    const double w = fine.weight[sub(s, t) * fine.taps + u];
                    if (w != 0) taps.emplace_back(fine.line[sub(s, t) * fine.taps + u], w / double(count));
                }
        std::stable_sort(taps.begin(), taps.end(), [](const auto& x, const auto& y) { return x.first < y.first; });
        int64_t slot = p * out.taps - 1;
        for (size_t e = 0; e < taps.size(); ++e) {
            if (e == 0 || taps[e].first != taps[e - 1].first) out.line[++slot] = taps[e].first;
            out.weight[slot] += taps[e].second;
        }
    }
    return out;
}

// The taps of one axis's output positions: (B, hogels·k, directions·k) positions i, j, merged by k where k > 1.
AxisTaps output_taps(const double* i, const double* j, int64_t batch, int64_t hogels, int64_t directions, int64_t k,
                     int64_t n, int64_t a, int mode, const Rules& rules, uint8_t* valid) {
    if (k == 1) return axis_taps(i, j, batch * hogels * directions, n, a, mode, rules, valid);
    std::vector<uint8_t> fine_valid(batch * hogels * directions * k * k);
    const AxisTaps fine = axis_taps(i, j, fine_valid.size(), n, a, mode, rules, fine_valid.data());
    return merge_subrays(fine, fine_valid.data(), batch, hogels, directions, k, valid);
}

template <typename Acc>
void fill(const AxisTaps& x, const AxisTaps& y, int64_t batch, int64_t cols, int64_t rows, int64_t width,
          int64_t gap, int32_t* row_ptr, int32_t* row_index, Acc* row_weight, int32_t* seg_ptr, int32_t* seg_start,
          int32_t* seg_length, int32_t* col_index, Acc* col_weight, int64_t* counts) {
    // rows: the non-zero taps of each output row, in order, as compressed rows over the whole batch
    int32_t taps = 0;
    for (int64_t b = 0; b < batch; ++b)
        for (int64_t r = 0; r < rows; ++r) {
            row_ptr[b * (rows + 1) + r] = taps;
            for (int64_t t = 0; t < y.taps; ++t) {
                const int64_t at = (b * rows + r) * y.taps + t;
                if (y.weight[at] != 0) {
                    row_index[taps] = y.line[at];
                    row_weight[taps++] = static_cast<Acc>(y.weight[at]);
                }
            }
            row_ptr[b * (rows + 1) + r + 1] = taps;
        }
    // columns: the most non-zero taps of any output column, then per sample its runs and buffer positions
    int64_t most = 1;
    for (int64_t c = 0; c < batch * cols; ++c) {
        int64_t used = 0;
        for (int64_t t = 0; t < x.taps; ++t) used += x.weight[c * x.taps + t] != 0;
        most = std::max(most, used);
    }
    std::vector<uint8_t> needed(width);
    std::vector<int32_t> position(width);  // buffer position of each source column inside a run
    int32_t segments = 0, longest = 0;
    seg_ptr[0] = 0;
    for (int64_t b = 0; b < batch; ++b) {
        std::fill(needed.begin(), needed.end(), 0);
        for (int64_t c = b * cols * x.taps; c < (b + 1) * cols * x.taps; ++c)
            if (x.weight[c] != 0) needed[x.line[c]] = 1;
        int32_t length = 0;  // of this sample's runs, one after another in the buffer
        for (int64_t k = 0, last = -1; k < width; ++k) {
            if (!needed[k]) continue;
            if (last < 0 || k - last > gap) {  // a new run
                seg_start[segments] = static_cast<int32_t>(k);
                seg_length[segments++] = 0;
            } else {  // the run grows over the gap's unneeded columns
                for (int64_t g = last + 1; g < k; ++g) position[g] = length++;
                seg_length[segments - 1] += static_cast<int32_t>(k - last - 1);
            }
            position[k] = length++;
            ++seg_length[segments - 1];
            last = k;
        }
        seg_ptr[b + 1] = segments;
        longest = std::max(longest, length);
        for (int64_t k = 0; k < cols; ++k) {
            int64_t rank = 0;
            for (int64_t t = 0; t < x.taps; ++t) {
                const int64_t at = (b * cols + k) * x.taps + t;
                if (x.weight[at] == 0) continue;
                col_index[(b * most + rank) * cols + k] = position[x.line[at]];
                col_weight[(b * most + rank++) * cols + k] = static_cast<Acc>(x.weight[at]);
            }
            for (; rank < most; ++rank) {  // padding: the zero slot past the sample's runs, weight 0
                col_index[(b * most + rank) * cols + k] = length;
                col_weight[(b * most + rank) * cols + k] = Acc(0);
            }
        }
    }
    counts[0] = taps;
    counts[1] = segments;
    counts[2] = most;
    counts[3] = longest;
}

// One call's arguments, as fused.py's _TablesCall lays them out (one struct, not 28 positional arguments).
struct TablesCall {
    int64_t size;  // sizeof(TablesCall) as the caller laid it out
    const double *ix, *jx, *iy, *jy;
    int64_t batch, mx, kx, my, ky, k, nx, ax, ny, ay;
    int32_t mode, double_weights;
    int64_t gap;
    Rules rules;
    int32_t *row_ptr, *row_index;
    void* row_weight;
    int32_t *seg_ptr, *seg_start, *seg_length, *col_index;
    void* col_weight;
    uint8_t *valid_x, *valid_y;
    int64_t* counts;
};

void build(const TablesCall& c) {
    const AxisTaps x = output_taps(c.ix, c.jx, c.batch, c.mx, c.kx, c.k, c.nx, c.ax, c.mode, c.rules, c.valid_x);
    const AxisTaps y = output_taps(c.iy, c.jy, c.batch, c.my, c.ky, c.k, c.ny, c.ay, c.mode, c.rules, c.valid_y);
    const int64_t cols = c.mx * c.kx, rows = c.my * c.ky;
    if (c.double_weights)
        fill(x, y, c.batch, cols, rows, c.nx * c.ax, c.gap, c.row_ptr, c.row_index, static_cast<double*>(c.row_weight),
             c.seg_ptr, c.seg_start, c.seg_length, c.col_index, static_cast<double*>(c.col_weight), c.counts);
    else
        fill(x, y, c.batch, cols, rows, c.nx * c.ax, c.gap, c.row_ptr, c.row_index, static_cast<float*>(c.row_weight),
             c.seg_ptr, c.seg_start, c.seg_length, c.col_index, static_cast<float*>(c.col_weight), c.counts);
}

}  // namespace

extern "C" {

// Positions: float64 (B, Mx·k, Kx·k) for the x axis (ix, jx) and (B, My·k, Ky·k) for y (iy, jy), contiguous, for an
// output of Mx hogels × Kx directions (x) and My × Ky (y); k: antialias (1: point samples). mode: 0 nearest,
// 1 bilinear, 2 bicubic; double_weights: weights in float64 (else float32). Outputs, sized by the caller for the
// worst case (T = k²·taps per position): row_ptr (B, R+1), row_index/row_weight (B·R·T), seg_ptr (B+1),
// seg_start/seg_length (B·width), col_index/col_weight (B·T·K, written as (B, T', K)), valid_x (B·K), valid_y
// (B·R); counts = [row taps, segments, T', buffer length].
// Returns 0 on success, 3 out of memory, 4 another C++ error (`message` says which), 5 a TablesCall of another size.
int lftorch_build_tables(const TablesCall* call, char* message, int64_t message_size) {
    if (call->size != static_cast<int64_t>(sizeof(TablesCall))) return 5;
    return guard_c_abi([&] { build(*call); }, "the tables' temporaries", message, message_size);
}

}  // extern "C"
