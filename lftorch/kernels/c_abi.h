// The C ABI's one rule for every kernel of this folder: no C++ exception crosses it (there it would abort the
// process: a notebook or a DataLoader worker dies). Each entry point runs its work through `guard_c_abi`, which
// turns an exception into a status and a message for the Python side (lftorch/kernels/fused.py's _call raises
// MemoryError or RuntimeError with it). build.py hashes this header into every kernel's cache key.
#pragma once

#include <cstdint>
#include <cstdio>
#include <exception>
#include <new>

// Runs `work()`: returns 0; 3 where memory ran out (`message`: "out of memory for <memory_use>"); 4 for any other
// C++ exception (std::system_error where a thread cannot start, among others; `message`: its what()).
template <typename Work>
int guard_c_abi(Work work, const char* memory_use, char* message, int64_t message_size) {
    try {
        work();
        return 0;
    } catch (const std::bad_alloc&) {
        std::snprintf(message, message_size, "out of memory for %s", memory_use);
        return 3;
    } catch (const std::exception& error) {
        std::snprintf(message, message_size, "%s", error.what());
        return 4;
    } catch (...) {
        std::snprintf(message, message_size, "unknown C++ exception");
        return 4;
    }
}
