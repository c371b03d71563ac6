// A kernel's fresh outputs mapped by all its threads before any of them writes (the fused and the gather kernels').
//
// The operating system zeroes each page of a fresh output as it maps it, on the first write, and threads that write
// neighbouring parts fault on the same (huge) page, each waiting for the other's zeroing; with each thread mapping a
// contiguous share of every output first, they all zero at once. MADV_POPULATE_WRITE (Linux 5.14+) maps the pages
// as a write would, without changing their contents; where it is missing or refused, the pages are mapped as they
// are written. Cheap where they are mapped already.
#pragma once

#include <atomic>
#include <cstdint>
#include <sys/mman.h>
#include <thread>

namespace lftorch_pages {

// Maps share `share` of `shares` of `[data, data + bytes)` (cut at 4 KiB pages; the last share to the end).
inline void populate_share(void* data, int64_t bytes, int64_t share, int64_t shares) {
#ifdef MADV_POPULATE_WRITE
    const uintptr_t page = 4096, start = reinterpret_cast<uintptr_t>(data);
    const uintptr_t begin = (start + bytes * share / shares) & ~(page - 1);
    const uintptr_t end = share + 1 == shares ? start + bytes : (start + bytes * (share + 1) / shares) & ~(page - 1);
    if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_POPULATE_WRITE);
#else
    (void)data, (void)bytes, (void)share, (void)shares;
#endif
}

// `regions` outputs (`data[k]`, `bytes[k]`) cut into `shares` shares each, mapped by the threads of one call: each
// thread calls map(), which takes shares from a counter (a thread that starts late finds fewer or none) and returns
// once all are mapped.
struct Together {
    void* const* data;
    const int64_t* bytes;
    int regions;
    int64_t shares;
    std::atomic<int64_t> next{0}, mapped{0};

    void map() {
        for (int64_t share; (share = next.fetch_add(1)) < shares; mapped.fetch_add(1))
            for (int k = 0; k < regions; ++k) populate_share(data[k], bytes[k], share, shares);
        while (mapped.load() < shares) std::this_thread::yield();
    }
};

}  // namespace lftorch_pages
