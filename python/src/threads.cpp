// The process's thread pool, resizable while queries run (each call leases the pool it started on).
#include <mutex>
#include <thread>

#include "common.hpp"

namespace boxwood::python {

namespace {
std::mutex pool_mutex;
std::shared_ptr<ThreadPool>& current_pool() {
    static std::shared_ptr<ThreadPool> pool;
    return pool;
}
std::size_t hardware_threads() { return std::max<std::size_t>(1, std::thread::hardware_concurrency()); }
}  // namespace

std::shared_ptr<ThreadPool> pool_lease() {
    std::lock_guard lock(pool_mutex);
    auto& pool = current_pool();
    if (!pool) pool = std::make_shared<ThreadPool>(hardware_threads());
    return pool;
}

void set_pool_size(std::size_t threads) {
    if (threads == 0) threads = hardware_threads();
    std::shared_ptr<ThreadPool> old;
    {
        std::lock_guard lock(pool_mutex);
        auto& pool = current_pool();
        if (pool && pool->size() == threads) return;
        // The new pool is made outside no lock that a query needs; the old one is released after the swap,
        // and joins its workers only once no running call holds it.
        old = std::exchange(pool, std::make_shared<ThreadPool>(threads));
    }
    nb::gil_scoped_release release;  // joining the old pool's workers may wait for a running query
    old.reset();
}

std::size_t pool_size() { return pool_lease()->size(); }

std::size_t resolve_threads(nb::handle threads) {
    if (threads.is_none()) return 0;
    const long n = nb::cast<long>(threads);
    if (n < 1) throw nb::value_error("threads must be None (all cores) or a positive integer");
    return std::size_t(n);
}

BatchOptions batch_options(nb::handle threads, const std::string& ray_order) {
    BatchOptions options{resolve_threads(threads)};
    if (ray_order == "auto") options.order = RayOrder::automatic;
    else if (ray_order == "input") options.order = RayOrder::input;
    else if (ray_order == "sorted") options.order = RayOrder::sorted;
    else throw nb::value_error(("ray_order must be 'auto', 'input' or 'sorted', got '" + ray_order + "'").c_str());
    return options;
}

void register_threads(nb::module_& m) {
    m.def("hardware_threads", &hardware_threads, "Hardware threads of this machine (the default pool size).");
    m.def("get_num_threads", &pool_size, "Threads in boxwood's pool: the most any call uses.");
    m.def(
        "set_num_threads",
        [](nb::handle n) {
            const long k = n.is_none() ? 0 : nb::cast<long>(n);
            if (k < 0) throw nb::value_error("set_num_threads: n must be None, 0 (all cores) or a positive integer");
            set_pool_size(std::size_t(k));
        },
        nb::arg("n").none(), "Resizes boxwood's pool to n threads (None or 0: one per hardware thread).");
}

}  // namespace boxwood::python
