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
// source columns the sample reads into a buffer that stays in L1, then takes its column taps from that buffer (four
// rows at a time, so that each tap's offset and weight are loaded once for the four).
//
// A row of the output is made from one source line per row tap: fast where the columns of a sample lie close
// together in a source row (a window, a mirror). Where they do not (a transposed or quarter-turned sample, whose
// output columns are source rows), the kernel makes the transposed rows instead — 16 at a time, into a strip that
// stays in L1 — and writes them into the output transposed, in 8 × 8 tiles (AVX2 registers for 4-byte elements on
// the avx2 and avx512 paths of build.py, plain C++ otherwise). Every line's source segment is prefetched (into L2)
// four lines ahead. Threads: the output planes (b, c), taken one at a time by each (std::thread, see parallel()).
//
// Errors never cross the C ABI: the entry point catches every C++ exception and returns a status with a message.
#include "c_abi.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <exception>
#include <memory>
#include <new>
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
    std::vector<int64_t> sample_offset;  // relative to `lo`, the least of the sample offsets
    std::vector<T> sample_weight;
    int64_t lo, span;  // the sample offsets lie in [lo, lo + span)
    // runs of consecutive source elements along a line (step +1: a window, -1: a mirrored one), for a copy
    struct Run {
        int64_t start, length, step;
    };
    std::vector<Run> runs;
    int64_t run_length, run_step;  // of every run where all have the same, else 0
};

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
    o.transposed = col_span > row_span;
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

inline void prefetch_segment(const char* from, int64_t bytes) {
    for (int64_t k = 0; k < bytes; k += 64) __builtin_prefetch(from + k, 0, 1);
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
// summed with their weights over the sample's segment into its buffer, then each output sample the weighted sum of
// its taps in the buffer, four lines at a time (each tap's offset and weight loaded once for the four).
constexpr int64_t weighed_together = 4;

template <typename T>
inline void weigh_lines(const T* from, int64_t l0, int64_t count, T* __restrict__ to, int64_t pitch,
                        T* __restrict__ buffer, const Oriented<T>& o) {
    for (int64_t g = 0; g < count; ++g) {
        T* __restrict__ sum = buffer + g * o.span;
        bool empty = true;
        for (int64_t u = 0; u < o.line_taps; ++u) {
            const T w = o.line_weight[(l0 + g) * o.line_taps + u];
            if (w == T(0)) continue;
            const T* __restrict__ in = from + o.line_offset[(l0 + g) * o.line_taps + u] + o.lo;
            if (empty)
                for (int64_t x = 0; x < o.span; ++x) sum[x] = w * in[x];
            else
                for (int64_t x = 0; x < o.span; ++x) sum[x] += w * in[x];
            empty = false;
        }
        if (empty)  // a line without data (a refocus shifted it in from outside)
            for (int64_t x = 0; x < o.span; ++x) sum[x] = T(0);
    }
    const int64_t* __restrict__ at = o.sample_offset.data();
    const T* __restrict__ weight = o.sample_weight.data();
    if (o.taps == 2 && count == weighed_together) {  // the common refocus: two taps per sample
        const T *b0 = buffer, *b1 = buffer + o.span, *b2 = buffer + 2 * o.span, *b3 = buffer + 3 * o.span;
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
        const T* sum = buffer + g * o.span;
        for (int64_t q = 0; q < o.width; ++q) {
            T acc = 0;
            for (int64_t v = 0; v < o.taps; ++v) acc += weight[q * o.taps + v] * sum[at[q * o.taps + v]];
            to[g * pitch + q] = acc;
        }
    }
}

// The 8 × 8 tile of `strip` (8 lines from `strip`, `pitch` apart) at column r into out rows r.., columns q..
template <typename E>
inline void transpose_tile(const E* strip, int64_t pitch, E* out, int64_t out_pitch, int64_t lines,
                           int64_t width) {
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
            _mm256_storeu_ps(o + k * out_pitch, _mm256_permute2f128_ps(r[k], r[k + 4], 0x20));
            _mm256_storeu_ps(o + (k + 4) * out_pitch, _mm256_permute2f128_ps(r[k], r[k + 4], 0x31));
        }
        return;
    }
#endif
    for (int64_t x = 0; x < width; ++x)
        for (int64_t y = 0; y < lines; ++y) out[x * out_pitch + y] = strip[y * pitch + x];
}

template <typename E, bool weighted>
void run_planes(const GatherCall& job, int64_t first, int64_t last) {
    const E* src = static_cast<const E*>(job.src);
    E* out = static_cast<E*>(job.out);
    Oriented<E> o;
    std::vector<E> buffer, strip;
    constexpr int64_t strip_lines = 16, ahead = 4, group = weighted ? weighed_together : 1;  // lines made at once
    int64_t loaded = -1;  // the sample whose tables `o` holds
    for (int64_t plane = first; plane < last; ++plane) {
        const int64_t c = plane % job.channels, b = plane / job.channels;
        if (b != loaded) {
            orient(job, b, weighted, o);
            if (weighted) buffer.resize(weighed_together * o.span);
            if (o.transposed) strip.resize(strip_lines * o.width);
            loaded = b;
        }
        const E* from = src + job.base[b] + c * job.channel_stride;
        E* dst = out + plane * job.rows * job.cols;
        auto lines = [&](int64_t l0, int64_t count, E* to, int64_t pitch) {  // lines l0.., `pitch` apart
            for (int64_t l = l0 + ahead; l < std::min(o.lines, l0 + count + ahead); ++l)
                for (int64_t u = 0; u < o.line_taps; ++u)
                    prefetch_segment(reinterpret_cast<const char*>(from + o.line_offset[l * o.line_taps + u] + o.lo),
                                     o.span * sizeof(E));
            if constexpr (weighted) weigh_lines(from, l0, count, to, pitch, buffer.data(), o);
            else
                for (int64_t k = 0; k < count; ++k) copy_line(from + o.line_offset[l0 + k], to + k * pitch, o);
        };
        if (!o.transposed) {
            for (int64_t r = 0; r < o.lines; r += group)
                lines(r, std::min(group, o.lines - r), dst + r * job.cols, job.cols);
            continue;
        }
        for (int64_t q0 = 0; q0 < o.lines; q0 += strip_lines) {  // output columns q0.. as transposed lines
            const int64_t n = std::min(strip_lines, o.lines - q0);
            for (int64_t k = 0; k < n; k += group)
                lines(q0 + k, std::min(group, n - k), strip.data() + k * o.width, o.width);
            for (int64_t k = 0; k < n; k += 8)
                for (int64_t r0 = 0; r0 < o.width; r0 += 8)
                    transpose_tile(strip.data() + k * o.width + r0, o.width, dst + r0 * job.cols + q0 + k, job.cols,
                                   std::min<int64_t>(8, n - k), std::min<int64_t>(8, o.width - r0));
        }
    }
}

// The planes are handed out one at a time from a shared counter: every thread, the caller's included, takes the
// next until none is left, and the call returns once every plane taken is done. Helpers are detached, so that one
// the system has not yet scheduled (a busy machine) never delays the call: it finds no plane left and exits,
// touching only the shared counters.
struct Shared {
    GatherCall job;
    void (*body)(const GatherCall&, int64_t, int64_t);
    int64_t total;
    std::atomic<int64_t> next{0}, done{0};
    std::atomic<bool> failed{false};
};

void take_planes(const std::shared_ptr<Shared>& shared) {
    for (int64_t plane; (plane = shared->next.fetch_add(1)) < shared->total; shared->done.fetch_add(1)) {
        try {
            shared->body(shared->job, plane, plane + 1);
        } catch (...) {
            shared->failed = true;
        }
    }
}

void parallel(const GatherCall& job, void (*body)(const GatherCall&, int64_t, int64_t)) {
    auto shared = std::make_shared<Shared>();
    shared->job = job;
    shared->body = body;
    shared->total = job.batch * job.channels;  // whole planes (b, c)
    // a thread costs ~50 µs to start: give each at least ~64k output samples
    const int64_t useful = std::max<int64_t>(1, job.batch * job.channels * job.rows * job.cols / 65536);
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>({job.threads, useful, shared->total}));
    for (int64_t t = 1; t < n; ++t) {
        try {
            std::thread(take_planes, shared).detach();
        } catch (...) {  // no thread to be had: the others (or the caller alone) take its planes
            break;
        }
    }
    take_planes(shared);
    while (shared->done.load() < shared->total) std::this_thread::yield();
    if (shared->failed) throw std::bad_alloc();
}


// The instance of run_planes for this call, or null for arguments it does not take.
void (*body_of(const GatherCall& c))(const GatherCall&, int64_t, int64_t) {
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

}  // namespace

extern "C" {

// Runs one call. Returns 0 on success; 1 for arguments it does not take (the caller takes the torch path);
// 3 out of memory; 4 another C++ error; 5 a GatherCall of another size. On 3 and 4 `message` (of `message_size`
// bytes) says what failed. The caller (maps.py's gather) has checked every offset against the source.
int lftorch_gather(const GatherCall* call, char* message, int64_t message_size) {
    if (call->size != static_cast<int64_t>(sizeof(GatherCall))) return 5;
    const GatherCall& c = *call;
    if (c.batch * c.channels * c.rows * c.cols == 0) return 0;
    const auto body = body_of(c);
    if (body == nullptr) return 1;
    return guard_c_abi([&] { parallel(c, body); }, "the gather's line buffers", message, message_size);
}

}  // extern "C"
