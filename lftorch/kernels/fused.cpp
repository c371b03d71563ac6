// The fused separable translation kernel: both passes of the README's geometry in one sweep over the output rows.
//
// For every output row (sample b, channel c, row r) the kernel
//   1. sums the source rows that row needs, each times its weight (the row taps of r), over the source
//      columns the sample needs (its column segments) into a small buffer that stays in L1/L2, and
//   2. writes the output row from that buffer: output column k is the sum over t < T of
//      column_weight[t][k] · buffer[column_index[t][k]] (T column taps, padded with weight 0 on a zero slot).
// The tables come from lftorch/kernels/fused.py, which computes them in float64 from the sampling positions;
// this file only moves data. Rows without taps (rays without data) are written as zeros.
//
// Plain C++17 with a C ABI (called through ctypes), no torch headers, so that it compiles in about a second.
// Threads: the calling thread and threads kept for the process (pool.h) take the output rows in blocks.

// Vector paths: build.py compiles this file once per path with that path's flags (none, -mavx2 -mfma, or the
// AVX-512 set) and loads the one the CPU runs; each path is an #if block below, beside the plain C++ that every
// path falls back to. All builds use -ffp-contract=off and the explicit code multiplies, then adds, so every path
// gives the scalar code's results bit for bit (tests/test_kernel_paths.py compares them). The AVX2 path makes no
// hardware gathers (see load8 below); the AVX-512 path does.
//
// Errors never cross the C ABI: the entry point catches every C++ exception and returns a status with a message.

#include "c_abi.h"
#include "pool.h"
#include "pages.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <exception>
#include <new>
#include <sys/mman.h>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <type_traits>
#include <thread>
#include <vector>
#if defined(__AVX2__) || defined(__AVX512F__)
#include <immintrin.h>
#endif

#if defined(__AVX512F__)
#define LFTORCH_PATH "avx512"
#elif defined(__AVX2__)
#define LFTORCH_PATH "avx2"
#else
#define LFTORCH_PATH "scalar"
#endif

namespace {

// The 16-bit types as their bits, converted by hand: every compiler and target takes them (_Float16 is not
// supported on x86-64 before GCC 12 and clang 15 without AVX-512 FP16).
struct BFloat16 {
    uint16_t bits;
};
struct Half {
    uint16_t bits;
};

// Loads as the accumulation type, stores with round-to-nearest-even (as torch's conversions).
inline float load(float v) { return v; }
inline double load(double v) { return v; }
inline float load(Half v) {  // exact: every float16 is a float32
    const uint32_t sign = (v.bits & 0x8000u) << 16, exponent = (v.bits >> 10) & 0x1fu, mantissa = v.bits & 0x3ffu;
    uint32_t u;
    if (exponent == 0x1fu) {
        u = sign | 0x7f800000u | (mantissa << 13);  // inf, NaN
    } else if (exponent != 0) {
        u = sign | ((exponent + 112u) << 23) | (mantissa << 13);  // rebias 15 -> 127
    } else {  // zero and subnormals: mantissa · 2^-24, exact in float
        const float f = static_cast<float>(mantissa) * 5.9604644775390625e-8f;
        std::memcpy(&u, &f, sizeof u);
        u |= sign;
    }
    float f;
    std::memcpy(&f, &u, sizeof f);
    return f;
}
inline float load(BFloat16 v) {
    uint32_t u = static_cast<uint32_t>(v.bits) << 16;
    float f;
    std::memcpy(&f, &u, sizeof f);
    return f;
}

template <typename T, typename Acc>
inline T store(Acc v) { return static_cast<T>(v); }

template <>
inline BFloat16 store<BFloat16, float>(float v) {
    uint32_t u;
    std::memcpy(&u, &v, sizeof u);
    if ((u & 0x7fffffffu) > 0x7f800000u) return BFloat16{static_cast<uint16_t>((u >> 16) | 0x40)};  // NaN stays NaN
    u += 0x7fffu + ((u >> 16) & 1u);
    return BFloat16{static_cast<uint16_t>(u >> 16)};
}

template <>
inline Half store<Half, float>(float v) {
    uint32_t u;
    std::memcpy(&u, &v, sizeof u);
    const uint16_t sign = static_cast<uint16_t>((u >> 16) & 0x8000u);
    u &= 0x7fffffffu;
    if (u > 0x7f800000u) return Half{static_cast<uint16_t>(sign | 0x7e00u)};  // NaN (torch's quiet NaN)
    if (u >= 0x477ff000u) return Half{static_cast<uint16_t>(sign | 0x7c00u)};  // from 65520 on: inf
    if (u >= 0x38800000u) {  // a normal float16 (from 2^-14): rebias 127 -> 15, round the 13 dropped bits to even
        u -= 0x38000000u;
        u += 0xfffu + ((u >> 13) & 1u);
        return Half{static_cast<uint16_t>(sign | (u >> 13))};
    }
    float f;  // a subnormal (or zero): the multiple of 2^-24 nearest, ties to even (the default rounding mode)
    std::memcpy(&f, &u, sizeof f);
    return Half{static_cast<uint16_t>(sign | static_cast<uint32_t>(std::nearbyint(f * 16777216.0f)))};
}

template <typename T> struct AccOf { using type = float; };
template <> struct AccOf<double> { using type = double; };

// The tables of one call (see fused.py, FusedTables). All indices are int32, weights are Acc.
template <typename Acc>
struct Tables {
    const int32_t* row_ptr;     // (B, R+1): row taps of output row r of sample b are [row_ptr[b][r], row_ptr[b][r+1])
    const int32_t* row_index;   // source row of each row tap
    const Acc* row_weight;      // its weight
    const int32_t* seg_ptr;     // (B+1): column segments of sample b are [seg_ptr[b], seg_ptr[b+1])
    const int32_t* seg_start;   // first source column of a segment
    const int32_t* seg_length;  // its length; a sample's segments lie one after another in the buffer
    int64_t taps;               // T, column taps per output column
    const int32_t* col_index;   // (B, T, K): buffer position of each column tap (the zero slot for padding)
    const Acc* col_weight;      // (B, T, K)
    int64_t batch;              // B of the tables: the input's batch, or 1 where every sample shares them
};

// Step 1 for up to four source rows at once, over all of a sample's column runs (segments):
// buf = (accumulate ? buf : 0) + sum of w[t]·row[t], one pass per run, the runs one after another in buf.
template <int N, typename Acc, typename T>
Acc* sum_rows(Acc* buf, const T* const* row, const Acc* w, const int32_t* seg_start, const int32_t* seg_length,
              int32_t segments, bool accumulate) {
    for (int32_t s = 0; s < segments; ++s) {
        const T* r[N];
        for (int t = 0; t < N; ++t) r[t] = row[t] + seg_start[s];
        const int64_t length = seg_length[s];
        for (int64_t k = 0; k < length; ++k) {
            Acc v = accumulate ? buf[k] : Acc(0);
            for (int t = 0; t < N; ++t) v += w[t] * load(r[t][k]);
            buf[k] = v;
        }
        buf += length;
    }
    return buf;
}

#if defined(__AVX512F__)
inline __m512 gather16(const float* buf, __m512i index) {
    return _mm512_mask_i32gather_ps(_mm512_setzero_ps(), 0xffff, index, buf, 4);
}

// The values of taps t and t+1 for 16 output columns. Where every column's tap t+1 reads the buffer element right
// after its tap t (bilinear's two directions of one hogel, in one run of columns), one 64-bit gather of 8 pairs per
// half fetches both taps, half the elements of two 32-bit gathers; otherwise two 32-bit gathers. Either way the
// same elements, so the same sums.
inline void gather_pair(const float* buf, __m512i first, __m512i second, __m512& a, __m512& b) {
    if (_mm512_cmpneq_epi32_mask(second, _mm512_add_epi32(first, _mm512_set1_epi32(1))) == 0) {
        // (the masked forms: GCC 12's plain ones read an undefined register and warn under -Wall)
        const __m512d none = _mm512_setzero_pd();
        const __m512 lo = _mm512_castpd_ps(_mm512_mask_i32gather_pd(
            none, 0xff, _mm512_maskz_extracti64x4_epi64(0xff, first, 0), buf, 4));
        const __m512 hi = _mm512_castpd_ps(_mm512_mask_i32gather_pd(
            none, 0xff, _mm512_maskz_extracti64x4_epi64(0xff, first, 1), buf, 4));
        const __m512i even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        a = _mm512_permutex2var_ps(lo, even, hi);
        b = _mm512_permutex2var_ps(lo, _mm512_add_epi32(even, _mm512_set1_epi32(1)), hi);
    } else {
        a = gather16(buf, first);
        b = gather16(buf, second);
    }
}
#elif defined(__AVX2__)
// No hardware gathers on the AVX2 path: Zen 3 (this project's AVX2 machine) takes twice as long for a vgatherdps of
// 8 elements as for 8 scalar loads inserted one by one (5.0 against 2.4 ns, in a loop over a row in L1). So its
// vectors are built from scalar loads, and from 64-bit loads where two taps read neighbouring buffer elements. On
// the bench's tables this took the column step (step 2) from 1.34 to 0.82 ns per output column with 4 taps (Table
// 5.1) and from 0.91 to 0.53 ns with 2 (the training batches), one thread.
//
// Measured and dropped (one thread, CPU time per call against this code, side by side in one process, on the bench's
// bilinear tables): step 2 for a sample's channels together, each column index, weight and neighbour test read once for
// up to 4 channels: equal to 8% slower on the four workloads, also with the channel count known at compile time (what
// step 2 costs is the buffer values' loads and inserts, which every channel still makes); on top of it the group's
// buffers interleaved (one 128-bit load per tap for 3 channels, 4x4 transposes to store; the interleaving a scalar
// pass): up to 1.4x slower; vpinsrd from memory in load8 instead of vmovss + vinsertps: equal within 2%.
// Where the time goes (perf, one thread): step 1, which streams the source rows from memory, takes 36% of run_rows
// on the training batch and 55% on Table 5.1 half; step 2 about 50% and 40%. The two run one after the other in a
// thread, so a thread waits on memory in step 1 and computes in step 2. Overlapping the two was measured and dropped
// (one thread, CPU time per kept call against this code, load 5-8, Table 5.1 half / 8x1152 batch): the next row's
// source lines prefetched a few per 8 columns of step 2 (prefetcht0, t1 or t2): 1.06-1.09x / 1.06x slower; the next
// row's step 1 itself done in slices between step 2's columns (every 32 or 128 columns, two row buffers): 1.14-1.21x
// / 1.42-1.48x slower.

// buf[index[0..7]] as one vector.
inline __m256 load8(const float* buf, const int32_t* index) {
    auto four = [&](const int32_t* i) {  // (the indices two at a time: half the loads)
        uint64_t i01, i23;
        std::memcpy(&i01, i, sizeof i01);
        std::memcpy(&i23, i + 2, sizeof i23);
        __m128 v = _mm_load_ss(buf + static_cast<uint32_t>(i01));
        v = _mm_insert_ps(v, _mm_load_ss(buf + (i01 >> 32)), 0x10);
        v = _mm_insert_ps(v, _mm_load_ss(buf + static_cast<uint32_t>(i23)), 0x20);
        return _mm_insert_ps(v, _mm_load_ss(buf + (i23 >> 32)), 0x30);
    };
    return _mm256_set_m128(four(index + 4), four(index));
}

// The pairs (buf[i], buf[i + 1]) at i = index[0..7], as a = the first of each pair and b = the second.
inline void load8_pairs(const float* buf, const int32_t* index, __m256& a, __m256& b) {
    auto two = [&](int32_t i, int32_t j) {  // [buf[i], buf[i+1], buf[j], buf[j+1]] (__m64 may alias floats)
        double low;
        std::memcpy(&low, buf + i, sizeof low);
        return _mm_loadh_pi(_mm_castpd_ps(_mm_set_sd(low)), reinterpret_cast<const __m64*>(buf + j));
    };
    const __m256 lo = _mm256_set_m128(two(index[4], index[5]), two(index[0], index[1]));  // pairs 0 1 | 4 5
    const __m256 hi = _mm256_set_m128(two(index[6], index[7]), two(index[2], index[3]));  // pairs 2 3 | 6 7
    a = _mm256_shuffle_ps(lo, hi, _MM_SHUFFLE(2, 0, 2, 0));
    b = _mm256_shuffle_ps(lo, hi, _MM_SHUFFLE(3, 1, 3, 1));
}

// Taps t and t+1 of 8 output columns: one 64-bit load per column where every column's tap t+1 reads the element
// after its tap t (neighbouring directions of one hogel), else 16 scalar loads. The same elements either way.
// `neighbours`: whether the sample's columns are mostly so (else the test is skipped: 6% of the step with 2 taps).
inline void load_taps8(const float* buf, bool neighbours, const int32_t* first, const int32_t* second, __m256& a,
                       __m256& b) {
    const __m256i f = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(first));
    const __m256i s = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(second));
    if (neighbours && _mm256_movemask_epi8(_mm256_cmpeq_epi32(s, _mm256_add_epi32(f, _mm256_set1_epi32(1)))) == -1) {
        load8_pairs(buf, first, a, b);
    } else {
        a = load8(buf, first);
        b = load8(buf, second);
    }
}
#endif

// Buffer elements past the zero slot that the vector code may load (a pair's second element) and not use.
constexpr int64_t kBufferSlack = 16;

// Whether write_row writes its vectors to memory past the caches itself (Stream = true) on this path, for
// these types: float32 on the vector paths. Other rows are streamed from a finished row (stream_row).
#if defined(__AVX2__)
constexpr bool kVectorPath = true;
#else
constexpr bool kVectorPath = false;
#endif
template <typename Acc, typename Out>
constexpr bool kStreamsItself = kVectorPath && std::is_same_v<Acc, float> && std::is_same_v<Out, float>;

// The columns before the first whose address is a multiple of `bytes` (at most `cols`): written by the scalar loop,
// so that a streamed row's vectors are aligned, as non-temporal stores need.
template <typename Out>
int64_t unaligned_head(const Out* out, int64_t cols, uintptr_t bytes) {
    const uintptr_t misaligned = reinterpret_cast<uintptr_t>(out) % bytes;
    if (misaligned % sizeof(Out) != 0) return cols;  // elements that never align: all scalar
    return std::min<int64_t>(cols, misaligned == 0 ? 0 : (bytes - misaligned) / sizeof(Out));
}

// Step 2: output column k is the sum over t < T of weight[t][k] · buf[index[t][k]], summed in t's order (multiply,
// then add), with T known at compile time (1 to 4) or, for T = 0, `run_time_taps` (bicubic's 16, antialiased
// tables). One pass, vectorised on the AVX2 and AVX-512 paths (float32): the sums of 8 or 16 columns in registers,
// the taps two at a time. Stream (where kStreamsItself): the vectors are written with non-temporal stores, as they
// are made (the stores drain while the next columns are computed, instead of a finished row's copy that waits on
// them all: 8x1152 batch 0.87x the CPU time, Table 5.1 full equal).
// (Run-time T summed tap by tap through a scratch row instead, as before: on Table 5.1 half bicubic, 1 thread, AVX2
// EPYC, 1.4x slower where GCC inlined it and vectorised those passes, 2.5x where it did not, from 7944138 on: out of
// line, it could not rule out that the scratch row aliased the buffer, and ran its scalar loop.)
// Not inlined: its ten instances inlined into run_rows made the bilinear rows (T = 2) 1.1-1.25x slower, 1 thread,
// training batch and 8x1152 batch; a call per row costs nothing measurable.
template <int T, bool Stream, typename Acc, typename Out>
[[gnu::noinline]] void write_row(const Acc* buf, const int32_t* index, const Acc* weight, int64_t run_time_taps,
                                 int64_t cols, Out* out, [[maybe_unused]] bool neighbours) {
    static_assert(!Stream || kStreamsItself<Acc, Out>, "rows of these types are streamed from a finished row");
    const int64_t taps = T > 0 ? T : run_time_taps;
    auto scalar = [&](int64_t from, int64_t to) {
        for (int64_t k = from; k < to; ++k) {
            Acc v = weight[k] * buf[index[k]];
            for (int64_t t = 1; t < taps; ++t) v += weight[t * cols + k] * buf[index[t * cols + k]];
            out[k] = store<Out>(v);
        }
    };
    int64_t k = 0;
#if defined(__AVX512F__)
    if constexpr (std::is_same_v<Acc, float> && std::is_same_v<Out, float>) {  // explicit 16-wide gathers
        if constexpr (Stream) scalar(0, k = unaligned_head(out, cols, 64));
        for (; k + 16 <= cols; k += 16) {
            auto w = [&](int64_t t) { return _mm512_loadu_ps(weight + t * cols + k); };
            auto at = [&](int64_t t) { return _mm512_loadu_si512(index + t * cols + k); };
            __m512 v = _mm512_setzero_ps(), a, b;
            int64_t t = 0;
            for (; t + 1 < taps; t += 2) {
                gather_pair(buf, at(t), at(t + 1), a, b);
                v = t == 0 ? _mm512_mul_ps(w(0), a) : _mm512_add_ps(v, _mm512_mul_ps(w(t), a));
                v = _mm512_add_ps(v, _mm512_mul_ps(w(t + 1), b));
            }
            if (t < taps) {
                a = gather16(buf, at(t));
                v = t == 0 ? _mm512_mul_ps(w(0), a) : _mm512_add_ps(v, _mm512_mul_ps(w(t), a));
            }
            if constexpr (Stream) _mm512_stream_ps(out + k, v); else _mm512_storeu_ps(out + k, v);
        }
    }
#elif defined(__AVX2__)
    if constexpr (std::is_same_v<Acc, float> && std::is_same_v<Out, float>) {  // 8 columns at a time
        if constexpr (Stream) scalar(0, k = unaligned_head(out, cols, 32));
        for (; k + 8 <= cols; k += 8) {
            auto w = [&](int64_t t) { return _mm256_loadu_ps(weight + t * cols + k); };
            __m256 v = _mm256_setzero_ps(), a, b;
            int64_t t = 0;
            for (; t + 1 < taps; t += 2) {
                load_taps8(buf, neighbours, index + t * cols + k, index + (t + 1) * cols + k, a, b);
                v = t == 0 ? _mm256_mul_ps(w(0), a) : _mm256_add_ps(v, _mm256_mul_ps(w(t), a));
                v = _mm256_add_ps(v, _mm256_mul_ps(w(t + 1), b));
            }
            if (t < taps) {
                a = load8(buf, index + t * cols + k);
                v = t == 0 ? _mm256_mul_ps(w(0), a) : _mm256_add_ps(v, _mm256_mul_ps(w(t), a));
            }
            if constexpr (Stream) _mm256_stream_ps(out + k, v); else _mm256_storeu_ps(out + k, v);
        }
    }
#endif
    scalar(k, cols);
}

// A finished row written to memory past the caches (non-temporal stores, on the vector paths): an output far larger
// than the caches is not read back soon, and streaming it saves reading every line before writing it.
template <typename T>
void stream_row(T* out, const T* row, int64_t cols) {
    int64_t k = 0;
#if defined(__AVX2__)
    constexpr int64_t per = 32 / sizeof(T);
    for (; k < cols && reinterpret_cast<uintptr_t>(out + k) % 32 != 0; ++k) out[k] = row[k];
    for (; k + per <= cols; k += per)
        _mm256_stream_si256(reinterpret_cast<__m256i*>(out + k),
                            _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + k)));
#endif
    std::memcpy(out + k, row + k, (cols - k) * sizeof(T));
}

template <typename T>
struct Job {
    const T* src;
    int64_t batch, channels, src_stride_b, src_stride_c, src_stride_h;  // strides in elements; columns are dense
    T* out;
    int64_t out_rows, out_cols, out_stride_b, out_stride_c, out_stride_h;
    int64_t buffer_length;  // the longest sample's segments, plus the zero slot
    bool stream;            // write the output with non-temporal stores
    bool fresh;             // the output was just allocated: its pages are mapped on first write
};

// Per table sample, whether more than half of its columns read taps 0 and 1 from neighbouring buffer elements.
template <typename Acc>
std::vector<uint8_t> neighbour_taps(const Tables<Acc>& tab, int64_t cols) {
    std::vector<uint8_t> neighbours(tab.batch, 0);
    for (int64_t tb = 0; tab.taps >= 2 && tb < tab.batch; ++tb) {
        const int32_t* index = tab.col_index + tb * tab.taps * cols;
        int64_t count = 0;
        for (int64_t k = 0; k < cols; ++k) count += index[cols + k] == index[k] + 1;
        neighbours[tb] = 2 * count > cols;
    }
    return neighbours;
}

// The output rows (items) of a call are handed out in blocks from a shared counter (lftorch_pool::Blocks) rather than
// split in equal parts up front: on a machine shared with other work, a thread that is not scheduled leaves its rows
// to the others. Blocks shrink towards the end (from 64 rows down to 1), so that the threads finish together (a last
// block of 64 rows is ~0.13 ms of Table 5.1 half on this project's AVX2 machine, that the other thread could wait
// for: ~5% of the call).
template <typename T>
void run_rows(const Job<T>& job, const Tables<typename AccOf<T>::type>& tab, const std::vector<uint8_t>& neighbours,
              lftorch_pool::Blocks& blocks) {
    using Acc = typename AccOf<T>::type;
    std::vector<Acc> buf(job.buffer_length + 1 + kBufferSlack);
    // rows that write_row streams itself need no finished row
    const bool streams_itself = job.stream && kStreamsItself<Acc, T>;
    std::vector<T> finished(job.stream && !streams_itself ? job.out_cols : 0);
    const int64_t rows = job.out_rows, cols = job.out_cols;
    for (int64_t first, last; blocks.take(first, last);) {
        for (int64_t item = first; item < last; ++item) {
            const int64_t r = item % rows, bc = item / rows, c = bc % job.channels, b = bc / job.channels;
            T* out = job.out + b * job.out_stride_b + c * job.out_stride_c + r * job.out_stride_h;
            const int64_t tb = tab.batch == 1 ? 0 : b;  // the sample's tables
            const int32_t tap0 = tab.row_ptr[tb * (rows + 1) + r], tap1 = tab.row_ptr[tb * (rows + 1) + r + 1];
            if (tap0 == tap1 || tab.taps == 0) {  // no ray of this row has data (or no column: hand-made tables)
                std::fill(out, out + cols, store<T>(Acc(0)));
                continue;
            }
            // 1. the weighted sum of the row's source rows over the sample's column runs, four rows per pass
            const T* plane = job.src + b * job.src_stride_b + c * job.src_stride_c;
            const int32_t first_seg = tab.seg_ptr[tb], segments = tab.seg_ptr[tb + 1] - first_seg;
            const int32_t *seg_start = tab.seg_start + first_seg, *seg_length = tab.seg_length + first_seg;
            Acc* end = buf.data();
            for (int32_t t = tap0; t < tap1; t += 4) {
                const T* row[4];
                const int n = static_cast<int>(std::min<int32_t>(4, tap1 - t));
                for (int u = 0; u < n; ++u) row[u] = plane + tab.row_index[t + u] * job.src_stride_h;
                const Acc* w = tab.row_weight + t;
                const bool more = t > tap0;
                switch (n) {
                    case 1: end = sum_rows<1>(buf.data(), row, w, seg_start, seg_length, segments, more); break;
                    case 2: end = sum_rows<2>(buf.data(), row, w, seg_start, seg_length, segments, more); break;
                    case 3: end = sum_rows<3>(buf.data(), row, w, seg_start, seg_length, segments, more); break;
                    default: end = sum_rows<4>(buf.data(), row, w, seg_start, seg_length, segments, more);
                }
            }
            *end = Acc(0);  // the zero slot that padded column taps read
            // 2. the output row from the buffer: streamed as it is made (where the path does so), else through a
            // finished row where it is streamed
            const int32_t* index = tab.col_index + tb * tab.taps * cols;
            const Acc* weight = tab.col_weight + tb * tab.taps * cols;
            T* target = job.stream && !streams_itself ? finished.data() : out;
            auto fixed = [&](auto taps, auto stream) {
                write_row<decltype(taps)::value, decltype(stream)::value>(buf.data(), index, weight, tab.taps, cols,
                                                                           target, neighbours[tb]);
            };
            auto write = [&](auto stream) {
                switch (tab.taps) {
                    case 1: fixed(std::integral_constant<int, 1>{}, stream); break;
                    case 2: fixed(std::integral_constant<int, 2>{}, stream); break;
                    case 3: fixed(std::integral_constant<int, 3>{}, stream); break;
                    case 4: fixed(std::integral_constant<int, 4>{}, stream); break;
                    default: fixed(std::integral_constant<int, 0>{}, stream);  // the taps at run time
                }
            };
            if (streams_itself) write(std::bool_constant<kStreamsItself<Acc, T>>{});  // (true: no other instance)
            else write(std::false_type{});
            if (target != out) stream_row(out, target, cols);
        }
    }
#if defined(__AVX2__)
    if (job.stream) _mm_sfence();  // this thread's streamed rows are in memory before the call returns
#endif
}

// Ask for transparent huge pages under a fresh output (where the kernel allows them on request): it is mapped on
// its first write, and 2 MiB pages take 512× fewer page faults than 4 KiB ones. Harmless where the kernel declines.
void advise_huge_pages(void* data, int64_t bytes) {
    const uintptr_t huge = 2u << 20, begin = (reinterpret_cast<uintptr_t>(data) + huge - 1) & ~(huge - 1),
                    end = (reinterpret_cast<uintptr_t>(data) + bytes) & ~(huge - 1);
#ifdef MADV_HUGEPAGE
    if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#endif
}

// Outputs from this size on are mapped up front by all threads (lftorch_pages::Together, pages.h).
constexpr int64_t kPopulateBytes = 8 << 20;

template <typename T>
void run(const Job<T>& job, const Tables<typename AccOf<T>::type>& tab, int threads) {
    const int64_t items = job.batch * job.channels * job.out_rows;
    // a helper costs ~10 µs to wake: give each at least ~64k output samples
    const int64_t useful = std::max<int64_t>(1, items * job.out_cols / 65536);
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>({threads, useful, items}));
    lftorch_pool::Blocks blocks(items, n);
    const std::vector<uint8_t> neighbours = neighbour_taps(tab, job.out_cols);
    const int64_t bytes = job.batch * job.out_stride_b * static_cast<int64_t>(sizeof(T));
    // A fresh output: mapped up front on all threads where it is large (in the huge pages that
    // lftorch.kernels.output.new_output asked for under it, where the system grants them: 1.3-1.9x faster than
    // 4 KiB pages on the bench's large outputs), else in huge pages as written.
    const bool populate = job.fresh && n > 1 && bytes >= kPopulateBytes;
    if (job.fresh && !populate) advise_huge_pages(job.out, bytes);
    // the n shares of the output to map, taken from a counter (by however many threads run)
    void* const regions[1] = {job.out};
    const int64_t sizes[1] = {bytes};
    lftorch_pages::Together together{regions, sizes, 1, n};
    auto work = [&] {
        if (populate) together.map();  // every share mapped before rows are written anywhere
        run_rows(job, tab, neighbours, blocks);
    };
    lftorch_pool::run_shared(n - 1, work);
}

// One call's arguments, as lftorch/kernels/fused.py's _FusedCall builds them (one struct, not two dozen positional
// arguments, so that a swapped argument cannot pass silently; `size` catches a Python side out of step with this).
struct FusedCall {
    int64_t size;  // sizeof(FusedCall) as the caller laid it out
    int32_t dtype;  // 0 float32, 1 float64, 2 float16, 3 bfloat16
    int32_t stream, fresh, threads;
    const void* src;
    int64_t src_shape[4], src_strides[4];  // (B, C, H, W), in elements
    void* out;
    int64_t out_shape[4], out_strides[4];
    int64_t buffer_length;
    const int32_t* row_ptr;
    const int32_t* row_index;
    const void* row_weight;
    const int32_t* seg_ptr;
    const int32_t* seg_start;
    const int32_t* seg_length;
    int64_t taps;
    const int32_t* col_index;
    const void* col_weight;
    int64_t table_batch;
};

template <typename T>
void entry(const FusedCall& call) {
    using Acc = typename AccOf<T>::type;
    Job<T> job{static_cast<const T*>(call.src), call.src_shape[0], call.src_shape[1], call.src_strides[0],
               call.src_strides[1], call.src_strides[2], static_cast<T*>(call.out), call.out_shape[2],
               call.out_shape[3], call.out_strides[0], call.out_strides[1], call.out_strides[2], call.buffer_length,
               call.stream != 0, call.fresh != 0};
    Tables<Acc> tab{call.row_ptr, call.row_index, static_cast<const Acc*>(call.row_weight), call.seg_ptr,
                    call.seg_start, call.seg_length, call.taps, call.col_index,
                    static_cast<const Acc*>(call.col_weight), call.table_batch};
    run(job, tab, call.threads);
}

}  // namespace

extern "C" {

// The vector path this library was built for: "scalar", "avx2" or "avx512".
const char* lftorch_vector_path() { return LFTORCH_PATH; }

// Runs one call. Returns 0 on success; 1 columns not dense; 2 unknown dtype; 3 out of memory; 4 another C++ error;
// 5 a FusedCall of another size. On 3 and 4 `message` (of `message_size` bytes) says what failed.
// The caller (fused.py's run) has checked the shapes and tables against each other.
int lftorch_fused_translate(const FusedCall* call, char* message, int64_t message_size) {
    if (call->size != static_cast<int64_t>(sizeof(FusedCall))) return 5;
    if (call->src_strides[3] != 1 || call->out_strides[3] != 1) return 1;
    // one instance per element type, in the order of the dtype codes
    static const decltype(&entry<float>) by_dtype[] = {entry<float>, entry<double>, entry<Half>, entry<BFloat16>};
    if (call->dtype < 0 || call->dtype > 3) return 2;
    return guard_c_abi([&] { by_dtype[call->dtype](*call); }, "the kernel's row buffers", message, message_size);
}

}  // extern "C"
