// Threads kept for the process, so that a kernel call does not start and join its own (~25 µs a thread here at
// best, ~90 µs on a loaded machine: 1-4% of a 2.3 ms call).
//
// `run_shared(helpers, work)` runs `work()` on the calling thread and on up to `helpers` kept threads at once.
// `work` must be right for any number of threads running it, from the caller alone up: it takes its items from a
// shared counter (a thread that starts late finds less or nothing left). So a thread that cannot be started (the
// system refuses one) is simply not there: the call runs on those that are, and never aborts. An exception thrown
// by `work` on any thread is rethrown to the caller once every thread has left `work`.
//
// Each concurrent call takes a pool of its own (an idle one, else a new one), so callers on several threads do not
// wait on each other. A forked child (a DataLoader worker) has none of its parent's threads: it starts pools of its
// own, leaving its parent's untouched (their locks may have been held at the fork).
#pragma once

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <exception>
#include <mutex>
#include <system_error>
#include <thread>
#include <unistd.h>
#include <vector>

namespace lftorch_pool {

class Pool {
   public:
    // Runs `work` (a callable) on this thread and on up to `helpers` threads of this pool.
    template <typename Work>
    void run(int64_t helpers, Work& work) {
        start(helpers);
        {
            std::lock_guard<std::mutex> lock(mutex_);
            task_ = &call<Work>;
            argument_ = &work;
            slots_ = std::min(helpers, started_);
        }
        wake_.notify_all();
        std::exception_ptr error;
        try {
            work();
        } catch (...) {
            error = std::current_exception();
        }
        std::unique_lock<std::mutex> lock(mutex_);
        slots_ = 0;  // a helper that has not woken yet stays out of this call
        done_.wait(lock, [&] { return active_ == 0; });
        if (!error) error = error_;
        error_ = nullptr;
        lock.unlock();
        if (error) std::rethrow_exception(error);
    }

   private:
    template <typename Work>
    static void call(void* work) {
        (*static_cast<Work*>(work))();
    }

    // Starts helpers until there are `helpers`; where the system refuses a thread, there are fewer.
    void start(int64_t helpers) {
        for (; started_ < helpers; ++started_) {
            try {
                std::thread(&Pool::serve, this).detach();
            } catch (const std::system_error&) {
                return;
            }
        }
    }

    // A helper: waits for a slot of a call, runs the call's work, and so on for the life of the process.
    void serve() {
        std::unique_lock<std::mutex> lock(mutex_);
        for (;;) {
            wake_.wait(lock, [&] { return slots_ > 0; });
            --slots_;
            ++active_;
            void (*task)(void*) = task_;
            void* argument = argument_;
            lock.unlock();
            std::exception_ptr error;
            try {
                task(argument);
            } catch (...) {
                error = std::current_exception();
            }
            lock.lock();
            if (error && !error_) error_ = error;
            if (--active_ == 0) done_.notify_all();
        }
    }

    std::mutex mutex_;
    std::condition_variable wake_, done_;
    void (*task_)(void*) = nullptr;
    void* argument_ = nullptr;
    int64_t slots_ = 0, active_ = 0;  // helpers the current call may still take; helpers inside it
    int64_t started_ = 0;             // touched only by the caller that holds this pool
    std::exception_ptr error_;
};

// The pools of this process not in use by a call. Never destroyed: their helpers wait in them until the process
// ends.
struct Pools {
    pid_t process = getpid();
    std::mutex mutex;
    std::vector<Pool*> idle;  // with room for every pool made: a pool's return never allocates
    size_t made = 0;
};

inline Pools& pools() {
    static std::atomic<Pools*> current{nullptr};
    Pools* mine = current.load();
    while (mine == nullptr || mine->process != getpid()) {  // the first call, or the first in a forked child
        Pools* fresh = new Pools;
        if (current.compare_exchange_strong(mine, fresh)) return *fresh;
        delete fresh;  // another thread of this process made them first
    }
    return *mine;
}

// Items [0, items) handed to the threads of a call in blocks from a shared counter (what `work` takes its items from):
// an eighth of what is left per thread, at most 64 items, so that the threads finish together.
class Blocks {
   public:
    Blocks(int64_t items, int64_t threads) : items_(items), threads_(threads) {}

    // The next block [first, last); false when every item is taken.
    bool take(int64_t& first, int64_t& last) {
        const int64_t left = items_ - next_.load(std::memory_order_relaxed);
        const int64_t size = std::max<int64_t>(1, std::min<int64_t>(64, left / (8 * threads_)));
        first = next_.fetch_add(size);
        last = std::min(items_, first + size);
        return first < items_;
    }

   private:
    const int64_t items_, threads_;
    std::atomic<int64_t> next_{0};
};

// Runs `work` on this thread and on up to `helpers` kept threads (see the top of this file).
template <typename Work>
void run_shared(int64_t helpers, Work& work) {
    if (helpers <= 0) {
        work();
        return;
    }
    Pools& all = pools();
    Pool* pool;
    {
        std::lock_guard<std::mutex> lock(all.mutex);
        if (all.idle.empty()) {
            all.idle.reserve(all.made + 1);
            all.idle.push_back(new Pool);
            ++all.made;
        }
        pool = all.idle.back();
        all.idle.pop_back();
    }
    struct Return {  // the pool goes back to the idle ones however the call ends
        Pools& all;
        Pool* pool;
        ~Return() {
            std::lock_guard<std::mutex> lock(all.mutex);
            all.idle.push_back(pool);  // (within the room reserved: no allocation, no throw)
        }
    } back{all, pool};
    pool->run(helpers, work);
}

}  // namespace lftorch_pool
