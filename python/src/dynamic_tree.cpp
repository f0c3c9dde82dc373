// The dynamic AABB tree (include/boxwood/dynamic_tree.hpp) bound as DynamicTree, over double boxes: boxes
// inserted, moved and removed in batches, box queries and all overlapping pairs. Queries may run from
// several Python threads; changes wait for them (a shared mutex taken after the GIL is released).
#include <shared_mutex>

#include "boxwood/dynamic_tree.hpp"
#include "common.hpp"

namespace boxwood::python {

namespace {

using namespace nb::literals;
using Tree = DynamicTree<double>;

std::vector<Aabb<double>> read_boxes(const AnyArray& lo, const AnyArray& hi) {
    const auto l = view_n3<double>(lo, "lo", true), h = view_n3<double>(hi, "hi", true);
    const std::size_t n = lo.shape(0);
    if (hi.shape(0) != n) throw nb::value_error("lo and hi must have the same length");
    std::vector<Aabb<double>> boxes(n);
    for (std::size_t i = 0; i < n; ++i) {
        boxes[i] = {{l(i, 0), l(i, 1), l(i, 2)}, {h(i, 0), h(i, 1), h(i, 2)}};
        const Aabb<double>& b = boxes[i];
        if (!(is_finite(b.lo) && is_finite(b.hi) && b.lo.x <= b.hi.x && b.lo.y <= b.hi.y && b.lo.z <= b.hi.z))
            throw nb::value_error(("boxes[" + std::to_string(i) + "]: need finite corners with lo <= hi on every axis").c_str());
    }
    return boxes;
}

std::vector<Tree::Handle> read_handles(const nb::ndarray<const std::int64_t, nb::ndim<1>, nb::device::cpu>& h) {
    std::vector<Tree::Handle> out(h.shape(0));
    for (std::size_t i = 0; i < out.size(); ++i) {
        const std::int64_t v = h(i);
        if (v < 0 || v >= std::int64_t(invalid_id))
            throw nb::value_error(("handles[" + std::to_string(i) + "] is not a box in the tree").c_str());
        out[i] = Tree::Handle(v);
    }
    return out;
}

class PyDynamicTree {
public:
    explicit PyDynamicTree(double margin) : tree_(Tree::Config{margin}) {}

    nb::object insert(const AnyArray& lo, const AnyArray& hi) {
        const std::vector<Aabb<double>> boxes = read_boxes(lo, hi);
        std::vector<std::int64_t> handles(boxes.size());
        {
            nb::gil_scoped_release release;
            std::unique_lock lock(*mutex_);
            for (std::size_t i = 0; i < boxes.size(); ++i) handles[i] = tree_.insert(boxes[i]);
        }
        const std::size_t n = handles.size();
        return to_numpy(std::move(handles), n);
    }
    void remove(const nb::ndarray<const std::int64_t, nb::ndim<1>, nb::device::cpu>& handles) {
        const std::vector<Tree::Handle> h = read_handles(handles);
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        check_all(h);
        for (const Tree::Handle x : h) tree_.remove(x);
    }
    nb::object move(const nb::ndarray<const std::int64_t, nb::ndim<1>, nb::device::cpu>& handles, const AnyArray& lo,
                    const AnyArray& hi) {
        const std::vector<Tree::Handle> h = read_handles(handles);
        const std::vector<Aabb<double>> boxes = read_boxes(lo, hi);
        if (boxes.size() != h.size()) throw nb::value_error("handles, lo and hi must have the same length");
        std::vector<std::uint8_t> moved(h.size());
        {
            nb::gil_scoped_release release;
            std::unique_lock lock(*mutex_);
            check_all(h);
            for (std::size_t i = 0; i < h.size(); ++i) moved[i] = tree_.move(h[i], boxes[i]);
        }
        const std::size_t n = moved.size();
        return to_numpy(std::move(moved), n, 0, nb::dtype<bool>());
    }
    nb::tuple query(const AnyArray& lo, const AnyArray& hi) const {
        const std::vector<Aabb<double>> boxes = read_boxes(lo, hi);
        const std::size_t n = boxes.size();
        std::vector<std::int64_t> offsets(n + 1, 0), handles;
        {
            nb::gil_scoped_release release;
            std::shared_lock lock(*mutex_);
            for (std::size_t i = 0; i < n; ++i) {
                const std::size_t first = handles.size();
                tree_.query(boxes[i], [&](Tree::Handle h) {
                    handles.push_back(h);
                    return true;
                });
                std::sort(handles.begin() + std::ptrdiff_t(first), handles.end());
                offsets[i + 1] = std::int64_t(handles.size());
            }
        }
        const std::size_t m = handles.size();
        return nb::make_tuple(to_numpy(std::move(offsets), n + 1), to_numpy(std::move(handles), m));
    }
    nb::object pairs() const {
        std::vector<std::int64_t> flat;
        {
            nb::gil_scoped_release release;
            std::shared_lock lock(*mutex_);
            const auto p = tree_.pairs();
            flat.resize(2 * p.size());
            for (std::size_t i = 0; i < p.size(); ++i) flat[2 * i] = p[i].first, flat[2 * i + 1] = p[i].second;
        }
        const std::size_t k = flat.size() / 2;
        return to_numpy(std::move(flat), k, 2);
    }
    nb::tuple box(std::int64_t handle) const {
        if (handle < 0 || handle >= std::int64_t(invalid_id))
            throw nb::value_error(("handle " + std::to_string(handle) + " is not a box in the tree").c_str());
        std::shared_lock lock(*mutex_);
        const Aabb<double> b = tree_.box(Tree::Handle(handle));
        return nb::make_tuple(nb::make_tuple(b.lo.x, b.lo.y, b.lo.z), nb::make_tuple(b.hi.x, b.hi.y, b.hi.z));
    }
    void rebuild(nb::handle threads) {
        const std::size_t cap = resolve_threads(threads);
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        tree_.rebuild_optimal(cap == 1 ? nullptr : lease.get());
    }
    std::size_t size() const { return tree_.size(); }
    int height() const { return tree_.height(); }
    std::string check() const {
        std::shared_lock lock(*mutex_);
        return tree_.check();
    }

private:
    // Every handle valid before any change is made, so a bad batch changes nothing.
    void check_all(const std::vector<Tree::Handle>& h) const {
        for (std::size_t i = 0; i < h.size(); ++i) {
            try {
                (void)tree_.box(h[i]);
            } catch (const std::invalid_argument&) {
                throw std::invalid_argument("handles[" + std::to_string(i) + "] = " + std::to_string(h[i]) +
                                            " is not a box in the tree");
            }
        }
    }

    Tree tree_;
    std::unique_ptr<std::shared_mutex> mutex_ = std::make_unique<std::shared_mutex>();
};

}  // namespace

void register_dynamic_tree(nb::module_& m) {
    using C = PyDynamicTree;
    nb::class_<C>(m, "DynamicTree")
        .def(nb::init<double>(), "margin"_a)
        .def("insert", &C::insert, "lo"_a, "hi"_a)
        .def("remove", &C::remove, "handles"_a)
        .def("move", &C::move, "handles"_a, "lo"_a, "hi"_a)
        .def("query", &C::query, "lo"_a, "hi"_a)
        .def("pairs", &C::pairs)
        .def("box", &C::box, "handle"_a)
        .def("rebuild", &C::rebuild, "threads"_a.none())
        .def("height", &C::height)
        .def("check", &C::check)
        .def("__len__", &C::size);
}

}  // namespace boxwood::python
