// The read probe of `lftorch bench`'s floor: how long this machine takes to read, once each, exactly the source
// values a translation needs, in the order of its rows. For each (sample, channel, needed source row) it sums the
// row's needed column runs, and nothing else. Any translation must read at least these values; the probe times
// that on the hardware as it is (cache lines, prefetchers and TLB included), where bytes over a streaming
// bandwidth assume every unneeded line in between is free to skip.
//
// Plain C++17 with a C ABI, built like fused.cpp (lftorch/kernels/build.py, one library per vector path; the
// AVX2 path is the plain loop below, which the compiler vectorises), float32 only.

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

#ifdef __AVX512F__
#include <immintrin.h>
#endif

namespace {

// A thread's running sum of everything it reads. The probe must read as fast as the machine can, so no work per
// run beyond the loads: vector accumulators carried across runs and rows, a masked load for a run's tail, one
// reduction per thread. (Reducing per run, as a first version did, made it slower than reading the whole rows.)
#ifdef __AVX512F__
struct Sum {
    __m512 acc = _mm512_setzero_ps();
    void add(const float* p, int64_t n) {
        int64_t k = 0;
        for (; k + 16 <= n; k += 16) acc = _mm512_add_ps(acc, _mm512_loadu_ps(p + k));
        if (k < n) acc = _mm512_add_ps(acc, _mm512_maskz_loadu_ps(static_cast<__mmask16>((1u << (n - k)) - 1), p + k));
    }
    double total() const {  // (not _mm512_reduce_add_ps: GCC 12's reads an undefined register and warns)
        float lane[16];
        _mm512_storeu_ps(lane, acc);
        double t = 0;
        for (float v : lane) t += v;
        return t;
    }
};
#else
struct Sum {  // 16 independent lanes, which compilers vectorise without reassociating floats
    float lane[16] = {};
    void add(const float* p, int64_t n) {
        int64_t k = 0;
        for (; k + 16 <= n; k += 16)
            for (int l = 0; l < 16; ++l) lane[l] += p[k + l];
        for (int l = 0; k < n; ++k, ++l) lane[l] += p[k];
    }
    double total() const {
        double t = 0;
        for (float v : lane) t += v;
        return t;
    }
};
#endif

}  // namespace

extern "C" {

// src: (B, C, H, W) float32 with element strides `strides`, columns dense. Sample b reads the rows
// rows[row_ptr[b]:row_ptr[b+1]] over the column runs seg_start/seg_length[seg_ptr[b]:seg_ptr[b+1]].
// Returns the sum of everything read (so that the reads cannot be optimised away).
double lftorch_read_runs(const float* src, const int64_t* strides, int64_t batch, int64_t channels,
                         const int64_t* row_ptr, const int32_t* rows, const int64_t* seg_ptr, const int32_t* seg_start,
                         const int32_t* seg_length, int threads) {
    const int64_t items = row_ptr[batch] * channels;  // (sample, channel, needed row)
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>(threads, items));
    const int64_t block = std::max<int64_t>(1, std::min<int64_t>(64, items / (8 * n)));  // as fused.cpp hands out rows
    std::atomic<int64_t> next{0};
    std::vector<double> partial(n, 0.0);
    auto work = [&](int64_t id) {
        Sum sum;
        for (int64_t first; (first = next.fetch_add(block)) < items;) {
            for (int64_t item = first; item < std::min(items, first + block); ++item) {
                // in the kernel's order: sample, then channel, then row. Sample b's items are
                // [row_ptr[b]·C, row_ptr[b+1]·C), and row_ptr[b]·C <= item exactly where row_ptr[b] <= item / C.
                const int64_t b = std::upper_bound(row_ptr, row_ptr + batch + 1, item / channels) - row_ptr - 1;
                const int64_t within = item - row_ptr[b] * channels, count = row_ptr[b + 1] - row_ptr[b];
                const int64_t c = within / count, at = row_ptr[b] + within % count;
                const float* row = src + b * strides[0] + c * strides[1] + rows[at] * strides[2];
                for (int64_t s = seg_ptr[b]; s < seg_ptr[b + 1]; ++s) sum.add(row + seg_start[s], seg_length[s]);
            }
        }
        partial[id] = sum.total();
    };
    std::vector<std::thread> pool;
    for (int64_t t = 1; t < n; ++t) pool.emplace_back(work, t);
    work(0);
    for (auto& th : pool) th.join();
    double total = 0;
    for (double v : partial) total += v;
    return total;
}

}  // extern "C"
