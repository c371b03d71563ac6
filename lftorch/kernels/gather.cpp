// lftorch's separable gather (lftorch/augment/functional.py): every geometric augmentation of a batch — crops,
// strides, box scales, mirrors, transposes, quarter turns, angular crops — composed into one map and applied in
// one pass, each output sample read once from the source and written once.
//
//     out[b, c, r, q] = sum_u sum_v wr[b, r, u] * wc[b, q, v] * src[base[b] + c * sc + ro[b, r, u] + co[b, q, v]]
//
// The offsets are in elements of src and may be negative (a mirror reads backwards); the caller checks that every
// one lies inside src. With one tap per axis and no weights it is a plain copy of elements of any size (uint8,
// float16, float32, float64, ...); with weights (a box filter) float32 or float64, accumulated in their own type.
// Threads: the output rows (b, c, r) are split into one contiguous block per thread (std::thread).
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>

namespace {

struct Job {
    const char* src;
    char* out;
    int64_t batch, channels, rows, cols;
    const int64_t* base;  // (batch,)
    int64_t channel_stride;
    const int64_t* row_offset;  // (batch, rows, row_taps)
    const double* row_weight;   // (batch, rows, row_taps) or null
    int64_t row_taps;
    const int64_t* col_offset;  // (batch, cols, col_taps)
    const double* col_weight;   // (batch, cols, col_taps) or null
    int64_t col_taps;
};

// A sample's columns as runs of consecutive source elements (step +1: a plain window, -1: a mirrored one), so that
// a row is copied run by run rather than element by element; other steps (a transpose) stay single elements.
struct Run {
    int64_t start, length, step;
};

void runs_of(const int64_t* cols, int64_t n, std::vector<Run>& runs) {
    runs.clear();
    for (int64_t q = 0; q < n;) {
        int64_t step = q + 1 < n ? cols[q + 1] - cols[q] : 1;
        if (step != 1 && step != -1) step = 0;
        int64_t length = 1;
        while (step != 0 && q + length < n && cols[q + length] - cols[q + length - 1] == step) ++length;
        runs.push_back({cols[q], length, step});
        q += length;
    }
}

// Copies plane by plane (one sample's channel): row by row, run by run, where the output's columns come in runs of
// the source (a window, a mirror); else (a transposed sample, whose columns are source rows) in blocks of 16
// columns, so that each source line read serves 16 output rows and each row is written 16 elements at a time.
// Runs of one row, forwards or backwards, into `to`; `to` is fresh output, never the source (hence restrict, which
// lets the compiler vectorise both loops).
template <typename E>
inline void copy_runs(const E* __restrict__ line, E* __restrict__ to, const std::vector<Run>& runs) {
    for (const Run& run : runs) {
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

// Copies plane by plane (one sample's channel): row by row, run by run, where the output's columns come in runs of
// the source (a window, a mirror); else (a transposed sample, whose columns are source rows) in blocks of 16
// columns, so that each source line read serves 16 output rows and each row is written 16 elements at a time.
template <typename E>
void copy_planes(const Job& job, int64_t first, int64_t last) {
    const E* src = reinterpret_cast<const E*>(job.src);
    E* out = reinterpret_cast<E*>(job.out);
    std::vector<Run> col_runs;
    int64_t loaded = -1;  // the sample whose runs are loaded
    for (int64_t plane = first; plane < last; ++plane) {
        const int64_t c = plane % job.channels, b = plane / job.channels;
        const int64_t* rows = job.row_offset + b * job.rows;
        const int64_t* cols = job.col_offset + b * job.cols;
        if (b != loaded) {
            runs_of(cols, job.cols, col_runs);
            loaded = b;
        }
        const E* from = src + job.base[b] + c * job.channel_stride;
        E* dst = out + plane * job.rows * job.cols;
        if (4 * static_cast<int64_t>(col_runs.size()) <= job.cols) {
            for (int64_t r = 0; r < job.rows; ++r) copy_runs(from + rows[r], dst + r * job.cols, col_runs);
        } else {  // a transposed sample: blocks of columns, each a source row read along r, written 16 wide
            constexpr int64_t block = 16;
            for (int64_t q0 = 0; q0 < job.cols; q0 += block) {
                const int64_t q1 = std::min(job.cols, q0 + block);
                for (int64_t r = 0; r < job.rows; ++r) {
                    const E* line = from + rows[r];
                    E* __restrict__ to = dst + r * job.cols;
                    for (int64_t q = q0; q < q1; ++q) to[q] = line[cols[q]];
                }
            }
        }
    }
}

template <typename T>
void weigh_rows(const Job& job, int64_t first, int64_t last) {
    const T* src = reinterpret_cast<const T*>(job.src);
    T* out = reinterpret_cast<T*>(job.out);
    std::vector<T> wc(job.cols * job.col_taps);
    int64_t loaded = -1;  // the sample whose column weights wc holds
    for (int64_t item = first; item < last; ++item) {
        const int64_t r = item % job.rows, bc = item / job.rows, c = bc % job.channels, b = bc / job.channels;
        if (b != loaded) {
            const double* w = job.col_weight + b * job.cols * job.col_taps;
            for (int64_t k = 0; k < job.cols * job.col_taps; ++k) wc[k] = static_cast<T>(w[k]);
            loaded = b;
        }
        const int64_t* cols = job.col_offset + b * job.cols * job.col_taps;
        T* dst = out + item * job.cols;
        std::fill(dst, dst + job.cols, T(0));
        for (int64_t u = 0; u < job.row_taps; ++u) {
            const int64_t tap = (b * job.rows + r) * job.row_taps + u;
            const T weight = static_cast<T>(job.row_weight[tap]);
            if (weight == T(0)) continue;
            const T* line = src + job.base[b] + c * job.channel_stride + job.row_offset[tap];
            for (int64_t q = 0; q < job.cols; ++q) {
                T acc = 0;
                for (int64_t v = 0; v < job.col_taps; ++v)
                    acc += wc[q * job.col_taps + v] * line[cols[q * job.col_taps + v]];
                dst[q] += weight * acc;
            }
        }
    }
}

template <typename F>
void parallel(const Job& job, int threads, F body, bool planes) {
    // items: output rows (b, c, r), or whole planes (b, c)
    const int64_t items = job.batch * job.channels * (planes ? 1 : job.rows);
    // a thread costs ~50 µs to start: give each at least ~64k output samples
    const int64_t useful = std::max<int64_t>(1, job.batch * job.channels * job.rows * job.cols / 65536);
    const int64_t n = std::max<int64_t>(1, std::min<int64_t>({threads, useful, items}));
    std::vector<std::thread> pool;
    for (int64_t t = 1; t < n; ++t) pool.emplace_back(body, job, items * t / n, items * (t + 1) / n);
    body(job, 0, items / n);
    for (auto& thread : pool) thread.join();
}

}  // namespace

extern "C" {

// kind: 0 = copy (one tap per axis, no weights) of elements of element_size bytes; 1 = weighted float32;
// 2 = weighted float64. Returns 0, or 1 for arguments it does not take.
int lftorch_gather(int kind, int element_size, const void* src, void* out, int64_t batch, int64_t channels,
                   int64_t rows, int64_t cols, const int64_t* base, int64_t channel_stride, const int64_t* row_offset,
                   const double* row_weight, int64_t row_taps, const int64_t* col_offset, const double* col_weight,
                   int64_t col_taps, int threads) {
    Job job{static_cast<const char*>(src), static_cast<char*>(out), batch, channels, rows, cols, base,
            channel_stride, row_offset, row_weight, row_taps, col_offset, col_weight, col_taps};
    if (batch * channels * rows * cols == 0) return 0;
    if (kind == 0) {
        if (row_taps != 1 || col_taps != 1) return 1;
        switch (element_size) {
            case 1: parallel(job, threads, copy_planes<uint8_t>, true); return 0;
            case 2: parallel(job, threads, copy_planes<uint16_t>, true); return 0;
            case 4: parallel(job, threads, copy_planes<uint32_t>, true); return 0;
            case 8: parallel(job, threads, copy_planes<uint64_t>, true); return 0;
            default: return 1;
        }
    }
    if (row_weight == nullptr || col_weight == nullptr) return 1;
    if (kind == 1 && element_size == 4) { parallel(job, threads, weigh_rows<float>, false); return 0; }
    if (kind == 2 && element_size == 8) { parallel(job, threads, weigh_rows<double>, false); return 0; }
    return 1;
}

}  // extern "C"
