// base/zeroed.h — an allocator for big arrays that must read as zeros but are mostly never
// written: calloc'd (the kernel's fresh pages for large sizes: nothing is touched, so nothing is
// resident until written) and never value-initialized element by element. A render server's
// assembled volume and its gradient records use it: memory grows with the blocks that arrive,
// not with the volume's size.
#ifndef SHASTRA_BASE_ZEROED_H_
#define SHASTRA_BASE_ZEROED_H_

#include <cstddef>
#include <cstdlib>
#include <new>
#include <vector>

namespace shastra {

template <typename T>
struct ZeroedAllocator {
  using value_type = T;
  ZeroedAllocator() = default;
  template <typename U>
  ZeroedAllocator(const ZeroedAllocator<U>&) noexcept {}
  T* allocate(size_t n) {
    void* p = std::calloc(n, sizeof(T));
    if (!p && n > 0) throw std::bad_alloc();
    return static_cast<T*>(p);
  }
  void deallocate(T* p, size_t) noexcept { std::free(p); }
  // resize() leaves the calloc'd zeros as they are (and untouched); explicit values are written.
  template <typename U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <typename U, typename... A>
  void construct(U* p, A&&... a) {
    ::new (static_cast<void*>(p)) U(static_cast<A&&>(a)...);
  }
  template <typename U>
  bool operator==(const ZeroedAllocator<U>&) const noexcept { return true; }
};

template <typename T>
using ZeroedVector = std::vector<T, ZeroedAllocator<T>>;

}  // namespace shastra

#endif  // SHASTRA_BASE_ZEROED_H_
