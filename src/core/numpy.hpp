// What the bindings of every part share: a numpy array that takes over a result vector.
#pragma once

#include <cstddef>
#include <initializer_list>
#include <utility>
#include <vector>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

namespace regcore {

// A numpy array of the given shape owning the heap copy of v (moved, not copied: the capsule
// frees it with the array).
template <class T>
nanobind::ndarray<nanobind::numpy, T> to_numpy(std::vector<T>&& v, std::initializer_list<std::size_t> shape) {
  auto* heap = new std::vector<T>(std::move(v));
  nanobind::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nanobind::ndarray<nanobind::numpy, T>(heap->data(), shape.size(), shape.begin(), owner);
}

}  // namespace regcore
