// The read probe of `lftorch bench`'s floor: how long this machine takes to read, once each, exactly the source
// values a translation needs, in the order of its rows. For each (sample, channel, needed source row) it sums the
// row's needed column runs, and nothing else. Any translation must read at least these values; the probe times
// that on the hardware as it is (cache lines, prefetchers and TLB included), where bytes over a streaming
// bandwidth assume every unneeded line in between is free to skip.
//
// Plain C++17 with a C ABI, built like fused.cpp (lftorch/kernels/build.py), float32 only.

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

namespace {

// The sum of one run; 16 independent lanes so that the compiler vectorises it without reassociating floats.
inline float sum_run(const float* p, int64_t n) {
    float lane[16] = {};
    int64_t k = 0;
    for (; k + 16 <= n; k += 16)
        for (int l = 0; l < 16; ++l) lane[l] += p[k + l];
    float total = 0;
    for (; k < n; ++k) total += p[k];
    for (float v : lane) total += v;
    return total;
}

}  // namespace

extern "C" {

// src: (B, C, H, W) float32 with element strides `strides`, columns dense. Sample b reads the rows
// rows[row_ptr[b]:row_ptr[b+1]] over the column runs seg_start/seg_length[seg_ptr[b]:seg_ptr[b+1]].
// Returns the sum of everything read (so that the reads cannot be optimised away).
double lftorch_read_runs(const float* src, const int64_t* strides, int64_t batch, int64_t channels,
                         const int64_t* row_ptr, const int32_t* rows, const int64_t* seg_ptr, const int32_t* seg_start,
                         const int32_t* seg_length, int threads) {
    const int64_t per_channel = row_ptr[batch];  // (sample, row) items of one channel
    const int64_t items = per_channel * channels;
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>(threads, items));
    const int64_t block = std::max<int64_t>(1, std::min<int64_t>(64, items / (8 * n)));  // as fused.cpp hands out rows
    std::atomic<int64_t> next{0};
    std::vector<double> partial(n, 0.0);
    auto work = [&](int64_t id) {
        double total = 0;
        for (int64_t first; (first = next.fetch_add(block)) < items;) {
            for (int64_t item = first; item < std::min(items, first + block); ++item) {
                const int64_t c = item / per_channel, at = item % per_channel;
                const int64_t b = std::upper_bound(row_ptr, row_ptr + batch + 1, at) - row_ptr - 1;
                const float* row = src + b * strides[0] + c * strides[1] + rows[at] * strides[2];
                float sum = 0;
                for (int64_t s = seg_ptr[b]; s < seg_ptr[b + 1]; ++s) sum += sum_run(row + seg_start[s], seg_length[s]);
                total += sum;
            }
        }
        partial[id] = total;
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
