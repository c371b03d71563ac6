// lftorch's separable gather (lftorch/augment/maps.py): every geometric augmentation of a batch — crops, strides,
// box scales, mirrors, transposes, quarter turns, angular crops — and a shift-sum refocus, composed into one map and
// applied in one pass, each output sample read from the source and written once.
//
//     out[b, c, r, q] = sum_u sum_v wr[b, r, u] * wc[b, q, v] * src[base[b] + c * sc + ro[b, r, u] + co[b, q, v]]
//
// The offsets are in elements of src and may be negative (a mirror reads backwards); the caller checks that every
// one lies inside src. With one tap per axis and no weights it is a plain copy of elements of any size (uint8,
// float16, float32, float64, ...); with weights (a box filter, a refocus) float32 or float64, accumulated in their
// own type, as lftorch/kernels/fused.cpp does: each output row first sums its source rows (the row taps) over the
// source columns the sample reads (its segments, packed) into a buffer that stays in L1, then takes its column taps
// from that buffer (four rows at a time, so that each tap's offset and weight are loaded once for the four).
//
// The source is any strided light field: an integral image, or the (B, C, Ny, Ay, Nx, Ax) view of other memory
// (lftorch/augment/source.py; the tables carry a hogel and a direction stride per axis). A line's segments are the
// stretches of it that its samples read, gaps shorter than a cache line read with them (segments_of): one for a
// window of an integral image; one per hogel read (a hogel's row of directions) on a hogel-major source, so that a
// scale by stride never reads the hogels it skips.
//
// A row of the output is made from one source line per row tap: fast where the columns of a sample lie close
// together in a source row (a window, a mirror). Where they do not (a transposed or quarter-turned sample, whose
// output columns are source rows: the map says which, col_axis, whatever the source's memory), the kernel makes
// the transposed rows instead — 16 at a time, into a strip that stays in L1 — and writes them into the output
// transposed, in 8 × 8 tiles (AVX2 registers for 4-byte elements on the avx2 and avx512 paths of build.py, plain
// C++ otherwise; streamed past the caches into a large output, a whole 64-byte line of each output row at a time,
// see stream_bytes). Every line's source segments are prefetched (into
// L2) four lines ahead. Threads: the output planes (b, c) and the validity planes, taken one at a time by each of the
// kept threads (lftorch/kernels/pool.h, see run_planes()), each sample's tables prepared once (Prepared), a
// fresh output mapped by all of them first.
//
// lftorch_gather_tables builds those tables (offsets and weights per output row and column) from each step's affine
// terms and a refocus's shifts, as maps.py's numpy walk does, bit for bit (see "the tables" below).
//
// Errors never cross the C ABI: the entry points catch every C++ exception and return a status with a message.
#include "c_abi.h"
#include "pages.h"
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
#include <mutex>
#include <new>
#include <stdexcept>
#include <thread>
#include <type_traits>
#include <vector>
#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace {

// One call's arguments, as lftorch/augment/maps.py's _GatherCall lays them out (one struct, not 17 positional
// arguments, so that a swapped argument cannot pass silently; `size` catches a Python side out of step with this).
struct GatherCall {
    int64_t size;  // sizeof(GatherCall) as the caller laid it out
    int32_t kind;  // 0 a copy (one tap per axis, no weights) of elements of element_size bytes; 1 weighted float32;
                   // 2 weighted float64
    int32_t element_size;
    int32_t threads;
    int32_t fresh;  // the outputs were just allocated (lftorch.kernels.output.new_output): mapped up front
    const void* src;
    void* out;
    int64_t batch, channels, rows, cols;
    const int64_t* base;  // (batch,)
    int64_t channel_stride;
    const int64_t* row_offset;  // (batch, rows, row_taps)
    const double* row_weight;   // (batch, rows, row_taps), null for a copy
    int64_t row_taps;
    const int64_t* col_offset;  // (batch, cols, col_taps)
    const double* col_weight;   // (batch, cols, col_taps), null for a copy
    int64_t col_taps;
    // (batch,): the source axis each sample's output columns read (1: a transposed or turned sample, made column by
    // column). From the map, not from the offsets' spans: every memory layout of one source then gets the same
    // arithmetic, in the same order, and the same output bit for bit
    const int64_t* col_axis;
    void* valid;                // (batch, 1, rows, cols) of the weighted output's type, or null: not asked for
    const uint8_t* valid_rows;  // (batch, rows): whether an output row has data
    const uint8_t* valid_cols;  // (batch, cols)
};

// One sample's tables as lines of an oriented plane: `lines` lines of `width` samples; line l reads the source at
// line_offset[l, u] (weights line_weight) and, along it, at the `width` sample offsets (`taps` each, weights
// sample_weight). Not transposed: the lines are the output rows; transposed: the output columns.
template <typename T>
struct Oriented {
    bool transposed;
    int64_t lines, width, line_taps, taps;
    const int64_t* line_offset;
    std::vector<T> line_weight;  // empty for a copy
    // relative to `lo`, the least of the sample offsets; weighted: positions in the packed segments instead
    std::vector<int64_t> sample_offset;
    std::vector<T> sample_weight;
    int64_t lo, span;  // the sample offsets lie in [lo, lo + span)
    // the stretches of [0, span) the samples read (see segments_of): all that is prefetched, and, weighted, summed
    // into a line's buffer, packed one after the other (`packed` elements in all)
    struct Segment {
        int64_t start, length, packed_at;
    };
    std::vector<Segment> segments;
    std::vector<int64_t> sorted;  // segments_of's scratch: the sample offsets in order
    int64_t packed, segment_length;  // segment_length: of every segment where all have the same, else 0
    // runs of consecutive source elements along a line (step +1: a window, -1: a mirrored one), for a copy
    struct Run {
        int64_t start, length, step;
    };
    std::vector<Run> runs;
    int64_t run_length, run_step;  // of every run where all have the same, else 0
};

// Gaps between the samples a line reads shorter than this many bytes are read with them (a cache line: skipping less
// saves no memory traffic). An integral image's samples lie close together, one segment, or a few where a scale by
// stride skips whole lines of it; a hogel-major source's (lftorch/augment/source.py) are a hogel's row of
// directions, a hogel (324 bytes for 9 × 9 float32) apart: one segment each, the rest of the hogel never read.
constexpr int64_t segment_gap_bytes = 64;

// The segments of `o` from its sample offsets (relative to o.lo), and, where `pack`, those offsets moved to their
// positions in the packed segments.
template <typename T>
void segments_of(Oriented<T>& o, bool pack) {
    std::vector<int64_t>& at = o.sorted;
    at.assign(o.sample_offset.begin(), o.sample_offset.end());
    // (a copy's offsets run one way, a window's forwards, a mirror's backwards: sorted in O(n); the taps of a box
    // filter or a refocus interleave, and are sorted)
    if (!std::is_sorted(at.begin(), at.end())) {
        if (std::is_sorted(at.rbegin(), at.rend())) std::reverse(at.begin(), at.end());
        else std::sort(at.begin(), at.end());
    }
    const int64_t gap = std::max<int64_t>(1, segment_gap_bytes / int64_t(sizeof(T)));
    o.segments.clear();
    o.packed = 0;
    for (size_t k = 0; k < at.size();) {
        size_t end = k + 1;
        while (end < at.size() && at[end] - at[end - 1] <= gap) ++end;
        const int64_t length = at[end - 1] - at[k] + 1;
        o.segments.push_back({at[k], length, o.packed});
        o.packed += length;
        k = end;
    }
    o.segment_length = o.segments.empty() ? 0 : o.segments[0].length;
    for (const auto& seg : o.segments)
        if (seg.length != o.segment_length) o.segment_length = 0;
    if (!pack) return;
    for (auto& v : o.sample_offset) {
        const auto seg = std::upper_bound(
            o.segments.begin(), o.segments.end(), v,
            [](int64_t x, const typename Oriented<T>::Segment& s) { return x < s.start; });
        v = v - (seg - 1)->start + (seg - 1)->packed_at;
    }
}

int64_t range_of(const int64_t* v, int64_t n, int64_t& lo) {
    int64_t hi = v[0];
    lo = v[0];
    for (int64_t k = 1; k < n; ++k) lo = std::min(lo, v[k]), hi = std::max(hi, v[k]);
    return hi - lo + 1;
}

template <typename T>
void orient(const GatherCall& job, int64_t b, bool weighted, Oriented<T>& o) {
    const int64_t* ro = job.row_offset + b * job.rows * job.row_taps;
    const int64_t* co = job.col_offset + b * job.cols * job.col_taps;
    int64_t row_lo, col_lo;
    const int64_t row_span = range_of(ro, job.rows * job.row_taps, row_lo);
    const int64_t col_span = range_of(co, job.cols * job.col_taps, col_lo);
    o.transposed = job.col_axis[b] != 0;
    const double* rw = weighted ? job.row_weight + b * job.rows * job.row_taps : nullptr;
    const double* cw = weighted ? job.col_weight + b * job.cols * job.col_taps : nullptr;
    const int64_t* along = o.transposed ? ro : co;
    const double* along_w = o.transposed ? rw : cw;
    o.lines = o.transposed ? job.cols : job.rows;
    o.width = o.transposed ? job.rows : job.cols;
    o.line_taps = o.transposed ? job.col_taps : job.row_taps;
    o.taps = o.transposed ? job.row_taps : job.col_taps;
    o.line_offset = o.transposed ? co : ro;
    o.lo = o.transposed ? row_lo : col_lo;
    o.span = o.transposed ? row_span : col_span;
    const int64_t n = o.width * o.taps;
    o.sample_offset.resize(n);
    for (int64_t k = 0; k < n; ++k) o.sample_offset[k] = along[k] - o.lo;
    segments_of(o, weighted);
    o.line_weight.clear();
    o.sample_weight.clear();
    if (weighted) {  // (float32 and float64 only)
        if constexpr (std::is_floating_point<T>::value) {
            const double* w = o.transposed ? cw : rw;
            o.line_weight.assign(w, w + o.lines * o.line_taps);
            o.sample_weight.assign(along_w, along_w + n);
        }
        return;
    }
    o.runs.clear();
    for (int64_t q = 0; q < o.width;) {
        int64_t step = q + 1 < o.width ? along[q + 1] - along[q] : 1;
        if (step != 1 && step != -1) step = 0;
        int64_t length = 1;
        while (step != 0 && q + length < o.width && along[q + length] - along[q + length - 1] == step) ++length;
        o.runs.push_back({along[q], length, step});
        q += length;
    }
    o.run_length = o.runs[0].length;
    o.run_step = o.runs[0].step;
    for (const auto& run : o.runs)
        if (run.length != o.run_length || run.step != o.run_step) o.run_length = o.run_step = 0;
}

// Prefetches (into L2) every 64-byte line of the segments of `o` on the source line at `line`.
template <typename E>
inline void prefetch_segments(const E* line, const Oriented<E>& o) {
    for (const auto& seg : o.segments) {
        const uintptr_t first = reinterpret_cast<uintptr_t>(line + seg.start) & ~uintptr_t(63);
        const uintptr_t last = reinterpret_cast<uintptr_t>(line + seg.start + seg.length);
        for (uintptr_t at = first; at < last; at += 64) __builtin_prefetch(reinterpret_cast<const void*>(at), 0, 1);
    }
}

// Line l of a copy: the runs of the sample, forwards or backwards, into `to` (fresh memory, never the source:
// hence restrict, which lets the compiler vectorise both loops). Runs of one length known at compile time (a
// view's worth of directions, 5, 7 or 9, after a stride or a mirror) are copied with fixed-size moves.
template <typename E, int64_t n, int64_t step>
inline void copy_runs_of(const E* __restrict__ line, E* __restrict__ to,
                         const std::vector<typename Oriented<E>::Run>& runs) {
    for (const auto& run : runs) {
        if constexpr (step == 1) {
            const E* __restrict__ in = line + run.start;
            for (int64_t i = 0; i < n; ++i) to[i] = in[i];
        } else {
            const E* __restrict__ in = line + run.start - (n - 1);
            for (int64_t i = 0; i < n; ++i) to[i] = in[n - 1 - i];
        }
        to += n;
    }
}

template <typename E>
inline void copy_line(const E* __restrict__ line, E* __restrict__ to, const Oriented<E>& o) {
    switch (o.run_length * o.run_step) {
        case 5: return copy_runs_of<E, 5, 1>(line, to, o.runs);
        case -5: return copy_runs_of<E, 5, -1>(line, to, o.runs);
        case 7: return copy_runs_of<E, 7, 1>(line, to, o.runs);
        case -7: return copy_runs_of<E, 7, -1>(line, to, o.runs);
        case 9: return copy_runs_of<E, 9, 1>(line, to, o.runs);
        case -9: return copy_runs_of<E, 9, -1>(line, to, o.runs);
        default: break;
    }
    for (const auto& run : o.runs) {
        const int64_t n = run.length;
        if (run.step == 1) {
            const E* __restrict__ in = line + run.start;
            for (int64_t i = 0; i < n; ++i) to[i] = in[i];
        } else {  // backwards (a mirror), or a single element
            const E* __restrict__ in = line + run.start - (n - 1);
            for (int64_t i = 0; i < n; ++i) to[i] = in[n - 1 - i];
        }
        to += n;
    }
}

// Lines l0 … l0 + count - 1 of a weighted gather (count <= 4), into `to`, `pitch` apart: each line's source lines
// summed with their weights over the sample's segments into its buffer (packed), then each output sample the
// weighted sum of its taps in the buffer, four lines at a time (each tap's offset and weight loaded once for the
// four).
constexpr int64_t weighed_together = 4;

// sum[packed] = w · line[segment] (`first`) or += it, over the segments; n: their one length known at compile time
// (0: each its own)
template <typename T, int64_t n>
inline void add_segments(const T* line, T* __restrict__ sum, T w, bool first,
                         const std::vector<typename Oriented<T>::Segment>& segments) {
    for (const auto& seg : segments) {
        const int64_t length = n != 0 ? n : seg.length;
        const T* __restrict__ in = line + seg.start;
        T* __restrict__ to = sum + seg.packed_at;
        if (first)
            for (int64_t x = 0; x < length; ++x) to[x] = w * in[x];
        else
            for (int64_t x = 0; x < length; ++x) to[x] += w * in[x];
    }
}

template <typename T>
inline void weigh_lines(const T* from, int64_t l0, int64_t count, T* __restrict__ to, int64_t pitch,
                        T* __restrict__ buffer, const Oriented<T>& o) {
    for (int64_t g = 0; g < count; ++g) {
        T* __restrict__ sum = buffer + g * o.packed;
        bool empty = true;
        for (int64_t u = 0; u < o.line_taps; ++u) {
            const T w = o.line_weight[(l0 + g) * o.line_taps + u];
            if (w == T(0)) continue;
            const T* line = from + o.line_offset[(l0 + g) * o.line_taps + u] + o.lo;
            switch (o.segment_length) {  // (a hogel-major source's: a hogel's row of 5, 7 or 9 directions)
                case 5: add_segments<T, 5>(line, sum, w, empty, o.segments); break;
                case 7: add_segments<T, 7>(line, sum, w, empty, o.segments); break;
                case 9: add_segments<T, 9>(line, sum, w, empty, o.segments); break;
                default: add_segments<T, 0>(line, sum, w, empty, o.segments);
            }
            empty = false;
        }
        if (empty)  // a line without data (a refocus shifted it in from outside)
            for (int64_t x = 0; x < o.packed; ++x) sum[x] = T(0);
    }
    const int64_t* __restrict__ at = o.sample_offset.data();
    const T* __restrict__ weight = o.sample_weight.data();
    if (o.taps == 2 && count == weighed_together) {  // the common refocus: two taps per sample
        const T *b0 = buffer, *b1 = buffer + o.packed, *b2 = buffer + 2 * o.packed, *b3 = buffer + 3 * o.packed;
        for (int64_t q = 0; q < o.width; ++q) {
            const int64_t a = at[2 * q], c = at[2 * q + 1];
            const T w = weight[2 * q], v = weight[2 * q + 1];
            to[q] = w * b0[a] + v * b0[c];
            to[pitch + q] = w * b1[a] + v * b1[c];
            to[2 * pitch + q] = w * b2[a] + v * b2[c];
            to[3 * pitch + q] = w * b3[a] + v * b3[c];
        }
        return;
    }
    for (int64_t g = 0; g < count; ++g) {
        const T* sum = buffer + g * o.packed;
        for (int64_t q = 0; q < o.width; ++q) {
            T acc = 0;
            for (int64_t v = 0; v < o.taps; ++v) acc += weight[q * o.taps + v] * sum[at[q * o.taps + v]];
            to[g * pitch + q] = acc;
        }
    }
}

// The 8 × 8 tile of `strip` (8 lines from `strip`, `pitch` apart) at column r into out rows r.., columns q..;
// `stream`: a whole tile of 4-byte elements on AVX2 is stored past the caches (`out` and `out_pitch` then keep
// every row 32-byte aligned, see streams()).
template <typename E>
inline void transpose_tile(const E* strip, int64_t pitch, E* out, int64_t out_pitch, int64_t lines,
                           int64_t width, bool stream) {
#if defined(__AVX2__) || defined(__AVX512F__)
    if (sizeof(E) == 4 && lines == 8 && width == 8) {
        const float* s = reinterpret_cast<const float*>(strip);
        __m256 r[8], t[8];
        for (int k = 0; k < 8; ++k) r[k] = _mm256_loadu_ps(s + k * pitch);
        for (int k = 0; k < 8; k += 2) {
            t[k] = _mm256_unpacklo_ps(r[k], r[k + 1]);
            t[k + 1] = _mm256_unpackhi_ps(r[k], r[k + 1]);
        }
        for (int k = 0; k < 8; k += 4) {
            r[k] = _mm256_shuffle_ps(t[k], t[k + 2], 0x44);
            r[k + 1] = _mm256_shuffle_ps(t[k], t[k + 2], 0xEE);
            r[k + 2] = _mm256_shuffle_ps(t[k + 1], t[k + 3], 0x44);
            r[k + 3] = _mm256_shuffle_ps(t[k + 1], t[k + 3], 0xEE);
        }
        float* o = reinterpret_cast<float*>(out);
        for (int k = 0; k < 4; ++k) {
            const __m256 low = _mm256_permute2f128_ps(r[k], r[k + 4], 0x20);
            const __m256 high = _mm256_permute2f128_ps(r[k], r[k + 4], 0x31);
            if (stream) {
                _mm256_stream_ps(o + k * out_pitch, low);
                _mm256_stream_ps(o + (k + 4) * out_pitch, high);
            } else {
                _mm256_storeu_ps(o + k * out_pitch, low);
                _mm256_storeu_ps(o + (k + 4) * out_pitch, high);
            }
        }
        return;
    }
#endif
    for (int64_t x = 0; x < width; ++x)
        for (int64_t y = 0; y < lines; ++y) out[x * out_pitch + y] = strip[y * pitch + x];
}

// Outputs from this size on are written past the caches where a transposed sample is (their reader finds them in
// memory either way). A transposed strip writes one 64-byte line in each of its output rows: stored through the
// caches, each of those lines is first read from memory, a store miss the hardware cannot prefetch (those writes
// took ~1.5 of the 4 ms of a 16-MB batch of transposed samples, 1 thread, AVX2); streamed, a whole line at a time,
// it is only written (the batch then takes ~3.3 ms, a plain one ~3).
constexpr int64_t stream_bytes = 4 << 20;

// Whether run_planes streams the transposed tiles of `job` (AVX2 or AVX-512 and 4-byte elements, its output that
// large, and every output row 32-byte aligned, as _mm256_stream_ps needs).
template <typename E>
bool streams(const GatherCall& job) {
#if defined(__AVX2__) || defined(__AVX512F__)
    return sizeof(E) == 4 && job.batch * job.channels * job.rows * job.cols * int64_t(sizeof(E)) >= stream_bytes &&
           reinterpret_cast<uintptr_t>(job.out) % 32 == 0 && job.cols % 8 == 0;
#else
    return false;
#endif
}

// Orders the streamed stores of this thread before whatever it does next (its next item, its report to the pool).
inline void end_streams() {
#if defined(__AVX2__) || defined(__AVX512F__)
    _mm_sfence();
#endif
}

// Each sample's Oriented tables, made once per call by the first thread that needs them (any other waits for them
// there): a sample's planes (its channels) and the threads that take them share one preparation, its sort included.
template <typename E>
class Prepared {
   public:
    Prepared(const GatherCall& job, bool weighted)
        : job_(job), weighted_(weighted), samples_(job.batch), once_(new std::once_flag[job.batch]) {}
    const Oriented<E>& operator[](int64_t b) {
        std::call_once(once_[b], [&] { orient(job_, b, weighted_, samples_[b]); });
        return samples_[b];
    }

   private:
    const GatherCall& job_;
    bool weighted_;
    std::vector<Oriented<E>> samples_;
    std::unique_ptr<std::once_flag[]> once_;
};

// A thread's scratch: a weighted line group's sums, a transposed sample's strip (grown as needed, kept across planes).
template <typename E>
struct Scratch {
    std::vector<E> buffer, strip;
};

// Output plane `plane` (b, c) from sample b's tables `o`.
template <typename E, bool weighted>
void run_plane(const GatherCall& job, int64_t plane, const Oriented<E>& o, Scratch<E>& scratch, bool stream) {
    constexpr int64_t strip_lines = 16, ahead = 4, group = weighted ? weighed_together : 1;  // lines made at once
    const int64_t c = plane % job.channels, b = plane / job.channels;
    if (weighted && int64_t(scratch.buffer.size()) < weighed_together * o.packed)
        scratch.buffer.resize(weighed_together * o.packed);
    if (o.transposed && int64_t(scratch.strip.size()) < strip_lines * o.width)
        scratch.strip.resize(strip_lines * o.width);
    E* const buffer = scratch.buffer.data();
    E* const strip = scratch.strip.data();
    const E* from = static_cast<const E*>(job.src) + job.base[b] + c * job.channel_stride;
    E* dst = static_cast<E*>(job.out) + plane * job.rows * job.cols;
    auto lines = [&](int64_t l0, int64_t count, E* to, int64_t pitch) {  // lines l0.., `pitch` apart
        for (int64_t l = l0 + ahead; l < std::min(o.lines, l0 + count + ahead); ++l)
            for (int64_t u = 0; u < o.line_taps; ++u)
                prefetch_segments(from + o.line_offset[l * o.line_taps + u] + o.lo, o);
        if constexpr (weighted) weigh_lines(from, l0, count, to, pitch, buffer, o);
        else
            for (int64_t k = 0; k < count; ++k) copy_line(from + o.line_offset[l0 + k], to + k * pitch, o);
    };
    if (!o.transposed) {
        for (int64_t r = 0; r < o.lines; r += group)
            lines(r, std::min(group, o.lines - r), dst + r * job.cols, job.cols);
        return;
    }
    for (int64_t q0 = 0; q0 < o.lines; q0 += strip_lines) {  // output columns q0.. as transposed lines
        const int64_t n = std::min(strip_lines, o.lines - q0);
        for (int64_t k = 0; k < n; k += group) lines(q0 + k, std::min(group, n - k), strip + k * o.width, o.width);
        auto tile = [&](int64_t k, int64_t r0) {
            transpose_tile(strip + k * o.width + r0, o.width, dst + r0 * job.cols + q0 + k, job.cols,
                           std::min<int64_t>(8, n - k), std::min<int64_t>(8, o.width - r0), stream);
        };
        if (stream)  // both halves of each output row's line one after the other: streamed as a whole line
            for (int64_t r0 = 0; r0 < o.width; r0 += 8)
                for (int64_t k = 0; k < n; k += 8) tile(k, r0);
        else  // (through the caches this order is the faster: ~20% at 16 MB)
            for (int64_t k = 0; k < n; k += 8)
                for (int64_t r0 = 0; r0 < o.width; r0 += 8) tile(k, r0);
    }
    if (stream) end_streams();
}

// The validity image of sample b (`valid`, of the weighted output's type T): valid[b, 0, r, q] = valid_rows[b, r] *
// valid_cols[b, q], as maps.py's IndexMap.valid multiplies them (1 or 0), written in the kernel's pass so that its
// fresh pages are mapped up front with the output's.
template <typename T>
void valid_plane(const GatherCall& job, int64_t b) {
    const uint8_t* rows = job.valid_rows + b * job.rows;
    const uint8_t* cols = job.valid_cols + b * job.cols;
    T* to = static_cast<T*>(job.valid) + b * job.rows * job.cols;
    const T* valid_row = nullptr;  // the first row with data: every other one is a copy of it
    for (int64_t r = 0; r < job.rows; ++r, to += job.cols) {
        if (!rows[r]) {
            std::fill(to, to + job.cols, T(0));
        } else if (valid_row != nullptr) {
            std::memcpy(to, valid_row, job.cols * sizeof(T));
        } else {
            for (int64_t q = 0; q < job.cols; ++q) to[q] = cols[q] ? T(1) : T(0);
            valid_row = to;
        }
    }
}

// Fresh outputs from this size on are mapped up front (a huge page: below it there is little to map).
constexpr int64_t populate_bytes = 2 << 20;

using Valid = void (*)(const GatherCall&, int64_t);

// The work items are the output planes (b, c), then (where asked, `valid`) the batch's validity planes, handed out
// one at a time from a shared counter to the caller and up to threads - 1 kept threads (lftorch/kernels/pool.h): a
// thread the system refuses, or one not yet scheduled on a busy machine, leaves its items to the others. Each
// sample's tables are prepared once (Prepared), by whichever thread first takes one of its planes. A fresh output is
// first mapped by all of them, in shares taken from a counter too.
template <typename E, bool weighted>
void run_planes(const GatherCall& job, Valid valid) {
    const int64_t planes = job.batch * job.channels, items = planes + (valid != nullptr ? job.batch : 0);
    const int64_t plane_bytes = job.rows * job.cols * job.element_size;
    const int64_t out_bytes = planes * plane_bytes, valid_bytes = valid != nullptr ? job.batch * plane_bytes : 0;
    // a helper costs ~10 µs to wake: give each at least ~64k output samples
    const int64_t useful = std::max<int64_t>(1, items * job.rows * job.cols / 65536);
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>({job.threads, useful, items}));
    const bool populate = job.fresh != 0 && out_bytes + valid_bytes >= populate_bytes;
    const bool stream = streams<E>(job);
    void* const data[] = {job.out, job.valid};
    const int64_t bytes[] = {out_bytes, valid_bytes};
    lftorch_pages::Together pages{data, bytes, valid != nullptr ? 2 : 1, n};
    Prepared<E> prepared(job, weighted);
    std::atomic<int64_t> next{0};
    auto work = [&] {
        if (populate) pages.map();  // every share of both outputs mapped before any plane is written
        Scratch<E> scratch;
        for (int64_t item; (item = next.fetch_add(1)) < items;) {
            if (item < planes) run_plane<E, weighted>(job, item, prepared[item / job.channels], scratch, stream);
            else valid(job, item - planes);
        }
    };
    lftorch_pool::run_shared(n - 1, work);
}

// The instance of run_planes for this call, or null for arguments it does not take.
void (*body_of(const GatherCall& c))(const GatherCall&, Valid) {
    if (c.kind == 0) {
        if (c.row_taps != 1 || c.col_taps != 1) return nullptr;
        switch (c.element_size) {
            case 1: return run_planes<uint8_t, false>;
            case 2: return run_planes<uint16_t, false>;
            case 4: return run_planes<uint32_t, false>;
            case 8: return run_planes<uint64_t, false>;
            default: return nullptr;
        }
    }
    if (c.row_weight == nullptr || c.col_weight == nullptr) return nullptr;
    if (c.kind == 1 && c.element_size == 4) return run_planes<float, true>;
    if (c.kind == 2 && c.element_size == 8) return run_planes<double, true>;
    return nullptr;
}

// ---------------------------------------------------------------------------------------------- the tables
//
// lftorch_gather_tables builds a map's row and column tables from each step's affine terms, as maps.py's walk
// (IndexMap.tables, the straightforward numpy path) does, bit for bit: a chain of a re-indexing step (`before`),
// a shift-sum refocus and another step (`after`), any of them absent. Output line (i, j) of axis α of sample b
// reads, through `after`, the refocused image's axis s = α ^ swap at hogel h = p0 + p1·i + t (each tap t) and
// direction d = q0 + q1·j; the refocus interpolates that line along hogels at h - shift·(d - (A-1)/2) (taps.py's
// line_taps: no data outside the band, the edge half-sample clamped); `before` re-indexes each of those taps into
// the source. The weights multiply in the walk's order, the taps come out in its order ((after, refocus, before),
// the last fastest), and the taps that weigh 0 on every line are pruned as Lines.pruned does.

// A re-indexing step as maps.py's Step holds it: per sample and output axis, terms p0, p1, q0, q1, label.
struct StepTerms {
    const uint8_t* swap;    // (batch,); null: no step
    const int64_t* terms;   // (batch, 2, 5)
    const int64_t* offsets;  // (batch, 2, taps): the taps' hogel offsets
    const double* weights;   // (batch, 2, taps)
    int64_t taps;
    int32_t plain;  // one tap of weight 1 at 0: no weight multiplied in (Step.pull)
};

// One call's arguments, as maps.py's _TablesCall lays them out.
struct TablesCall {
    int64_t size;  // sizeof(TablesCall) as the caller laid it out
    int64_t batch;
    StepTerms before, after;
    const double* shift;  // (batch,) hogels per direction step; null: no refocus (then no `after`)
    int32_t mode;         // the refocus's interpolation: 0 nearest, 1 bilinear, 2 bicubic
    double band_slack, cubic_a;  // taps.py's BAND_SLACK and CUBIC_A
    int64_t taps_per_axis[3];    // taps.py's TAPS_PER_AXIS of nearest, bilinear, bicubic
    int64_t shift_hogels[2], shift_directions[2];  // the refocused image's counts (x, y)
    int64_t source_hogels[2], source_directions[2];
    int64_t hogels[2], directions[2];  // the output's
    // elements of the source between hogels and between directions along x and y: an integral image's
    // (A·s, s) for samples s apart, a hogel-major source's (its hogels' size, s)
    int64_t hogel_stride[2], direction_stride[2];
    int64_t taps;       // taps per line before pruning: after.taps · the refocus's · before.taps
    int64_t* offset[2];  // per output axis (0: the columns, 1: the rows): (batch, N·A, taps) in elements
    double* weight[2];   // (batch, N·A, taps)
    uint8_t* valid[2];   // (batch, N·A): whether the line has data; written with a refocus only
    int64_t* label[2];   // (batch, N): the source hogel of each label
    int64_t* axis[2];    // (batch,): the source axis each sample's output axis reads
    int64_t kept[2];     // written: taps per line after pruning; the arrays then hold (batch, N·A, kept)
    int32_t weighted;    // written: whether any line has more than one tap or a weight other than 1
    int32_t outside;     // written: 1 + the output axis along which the map reads outside the source; 0: none
};

// taps.py's line_taps of position `pos` on an axis of n hogels: its taps' hogels and weights (0 outside the band);
// returns whether the position has data.
bool line_taps(double pos, int64_t n, const TablesCall& c, int64_t* hogel, double* weight) {
    const bool inside = lftorch_taps::in_band(pos, n, c.band_slack);
    const int64_t count = c.taps_per_axis[c.mode];
    lftorch_taps::taps_1d(lftorch_taps::clamp(pos, n), n, c.mode, count, c.band_slack, c.cubic_a, hogel, weight);
    if (!inside) std::fill(weight, weight + count, 0.0);
    return inside;
}

// One step's terms of sample b, output axis s: p0, p1, q0, q1, label (the identity where there is no step).
struct Affine {
    int64_t p0 = 0, p1 = 1, q0 = 0, q1 = 1, label = 0, swap = 0;
    const int64_t* taps = nullptr;
    const double* weights = nullptr;
    int64_t count = 1;
    bool weighted = false;
    Affine(const StepTerms& step, int64_t b, int64_t s) {
        if (step.swap == nullptr) return;
        const int64_t* t = step.terms + (b * 2 + s) * 5;
        p0 = t[0], p1 = t[1], q0 = t[2], q1 = t[3], label = t[4], swap = step.swap[b] ? 1 : 0;
        taps = step.offsets + (b * 2 + s) * step.taps;
        weights = step.weights + (b * 2 + s) * step.taps;
        count = step.taps;
        weighted = !step.plain;
    }
    int64_t tap(int64_t t) const { return taps ? taps[t] : 0; }
};

// Every line of output axis α of sample b; false where one reads outside the source.
bool build_lines(const TablesCall& c, int64_t alpha, int64_t b) {
    const int64_t n = c.hogels[alpha], a = c.directions[alpha], taps = c.taps;
    const Affine after(c.after, b, alpha);
    const int64_t s = alpha ^ after.swap;  // the axis of the refocused image (or of `before`'s output)
    const Affine before(c.before, b, s);
    const int64_t src = s ^ before.swap, hogel_stride = c.hogel_stride[src];
    c.axis[alpha][b] = src;
    const int64_t hogels = c.source_hogels[src], directions = c.source_directions[src];
    for (int64_t i = 0; i < n; ++i) {
        const int64_t label = before.p0 + before.p1 * (after.p0 + after.p1 * i + after.label) + before.label;
        if (label < 0 || label >= hogels) return false;
        c.label[alpha][b * n + i] = label;
    }
    const bool shifted = c.shift != nullptr;
    const int64_t shift_taps = shifted ? c.taps_per_axis[c.mode] : 1, shift_hogels = c.shift_hogels[s];
    const double centre = shifted ? (c.shift_directions[s] - 1) / 2.0 : 0.0;
    int64_t hs[4];
    double ws[4];
    for (int64_t j = 0; j < a; ++j) {  // (the direction's terms, then its lines hogel by hogel)
        const int64_t d = after.q0 + after.q1 * j, direction = before.q0 + before.q1 * d;
        if (direction < 0 || direction >= directions || (shifted && (d < 0 || d >= c.shift_directions[s])))
            return false;
        const int64_t direction_offset = direction * c.direction_stride[src];
        const double moved = shifted ? c.shift[b] * (double(d) - centre) : 0.0;  // line_taps of i - shift·(j - c)
        for (int64_t i = 0; i < n; ++i) {
            const int64_t line = (b * n + i) * a + j;
            int64_t* offset = c.offset[alpha] + line * taps;
            double* weight = c.weight[alpha] + line * taps;
            bool valid = true;
            for (int64_t u = 0; u < after.count; ++u) {
                const int64_t h = after.p0 + after.p1 * i + after.tap(u);
                const double wu = after.weighted ? after.weights[u] : 1.0;
                if (shifted) {
                    if (h < 0 || h >= shift_hogels) return false;
                    const bool inside = line_taps(double(h) - moved, shift_hogels, c, hs, ws);
                    if (wu != 0) valid = valid && inside;
                } else {
                    hs[0] = h, ws[0] = 1.0;
                }
                for (int64_t v = 0; v < shift_taps; ++v) {
                    const double wv = shifted ? wu * ws[v] : wu;
                    for (int64_t t = 0; t < before.count; ++t) {
                        const int64_t hogel = before.p0 + before.p1 * hs[v] + before.tap(t);
                        if (hogel < 0 || hogel >= hogels) return false;
                        *offset++ = hogel * hogel_stride + direction_offset;
                        *weight++ = before.weighted ? wv * before.weights[t] : wv;
                    }
                }
            }
            if (shifted) c.valid[alpha][line] = valid;
        }
    }
    return true;
}

// Lines.pruned of the axes in `axes` together: the taps that weigh 0 on every line of them dropped (unless all
// or none do), the kept ones moved to the front of each array.
void prune(TablesCall& c, const std::vector<int64_t>& axes) {
    std::vector<char> keep(c.taps, 0);
    for (int64_t alpha : axes) {
        const int64_t lines = c.batch * c.hogels[alpha] * c.directions[alpha];
        for (int64_t l = 0; l < lines; ++l)
            for (int64_t t = 0; t < c.taps; ++t) keep[t] |= c.weight[alpha][l * c.taps + t] != 0;
    }
    const int64_t count = std::count(keep.begin(), keep.end(), 1);
    for (int64_t alpha : axes) c.kept[alpha] = c.taps;
    if (count == c.taps || count == 0) return;
    for (int64_t alpha : axes) {
        const int64_t lines = c.batch * c.hogels[alpha] * c.directions[alpha];
        int64_t to = 0;
        for (int64_t k = 0; k < lines * c.taps; ++k)
            if (keep[k % c.taps]) c.offset[alpha][to] = c.offset[alpha][k], c.weight[alpha][to++] = c.weight[alpha][k];
        c.kept[alpha] = count;
    }
}

void build_tables(TablesCall& c) {
    for (int64_t m = 0; m < 3; ++m)  // (build_lines' tap buffers hold 4)
        if (c.taps_per_axis[m] < 1 || c.taps_per_axis[m] > 4)
            throw std::invalid_argument("taps per axis must be 1 to 4 (taps.py's TAPS_PER_AXIS)");
    c.outside = 0;
    for (int64_t alpha = 0; alpha < 2; ++alpha)
        for (int64_t b = 0; b < c.batch; ++b)
            if (!build_lines(c, alpha, b)) {
                c.outside = int32_t(alpha + 1);
                return;
            }
    if (c.hogels[0] == c.hogels[1] && c.directions[0] == c.directions[1]) {
        prune(c, {0, 1});
    } else {
        prune(c, {0});
        prune(c, {1});
    }
    c.weighted = 0;
    for (int64_t alpha = 0; alpha < 2; ++alpha) {
        const int64_t n = c.batch * c.hogels[alpha] * c.directions[alpha] * c.kept[alpha];
        c.weighted |= c.kept[alpha] > 1 || std::any_of(c.weight[alpha], c.weight[alpha] + n,
                                                          [](double w) { return w != 1.0; });
    }
}

}  // namespace

extern "C" {

// The kernel's size thresholds, for maps.py (which output is fresh) and the tests (a batch past stream_bytes):
// out[0] populate_bytes, out[1] stream_bytes.
void lftorch_gather_limits(int64_t* out) {
    out[0] = populate_bytes;
    out[1] = stream_bytes;
}

// Builds one map's tables (see build_tables). Returns 0 (`outside` says whether the map reads outside the
// source); 3 out of memory; 4 another C++ error; 5 a TablesCall of another size. The caller (maps.py) has checked
// the arrays' shapes and that the shifts are finite.
int lftorch_gather_tables(TablesCall* call, char* message, int64_t message_size) {
    if (call->size != static_cast<int64_t>(sizeof(TablesCall))) return 5;
    return guard_c_abi([&] { build_tables(*call); }, "the gather's table pruning", message, message_size);
}

// Runs one call. Returns 0 on success; 1 for arguments it does not take (the caller takes the torch path);
// 3 out of memory; 4 another C++ error; 5 a GatherCall of another size. On 3 and 4 `message` (of `message_size`
// bytes) says what failed. The caller (maps.py's gather) has checked every offset against the source.
int lftorch_gather(const GatherCall* call, char* message, int64_t message_size) {
    if (call->size != static_cast<int64_t>(sizeof(GatherCall))) return 5;
    const GatherCall& c = *call;
    // (no channels: no planes, but an asked-for validity image is still written)
    if (c.batch * c.rows * c.cols == 0 || (c.channels == 0 && c.valid == nullptr)) return 0;
    const auto body = body_of(c);
    if (body == nullptr) return 1;
    Valid valid = nullptr;
    if (c.valid != nullptr) {
        if (c.kind == 0) return 1;  // a validity image comes with a refocus, which is weighted
        valid = c.kind == 1 ? valid_plane<float> : valid_plane<double>;
    }
    return guard_c_abi([&] { body(c, valid); }, "the gather's line buffers", message, message_size);
}

}  // extern "C"
