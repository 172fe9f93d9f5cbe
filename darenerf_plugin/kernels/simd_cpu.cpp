// 32-byte vectors for the compiled CPU kernels (kernels/native.py compiles this file first, then the others).
//
// Why: the filters and sums of the kernels run along rows of 16-300 values. Left to itself the compiler splits a
// block of sums into 8 + 4 + 2 + 1 + 1 lanes and spills them, or widens float sums to double; spelled as vectors
// through the GCC / Clang vector extension they stay in registers (the build's -march decides the instructions:
// two SSE registers, one AVX register or half an AVX-512 one): the DTCWT and TV kernels of one step at the quick
// video preset's final grid 1.35-1.9x faster than with one pass per filter tap (benchmarks/bench_kernel_sources.py).
#include <cstdint>
#include <cstring>

namespace darenerf_simd {

template <typename T>
struct Vec {
  typedef T type __attribute__((vector_size(32)));
  static constexpr int64_t n = 32 / sizeof(T);  // lanes
};

// unaligned load and store (memcpy of one vector compiles to one move)
template <typename T>
inline typename Vec<T>::type load(const T* p) {
  typename Vec<T>::type v;
  std::memcpy(&v, p, sizeof v);
  return v;
}

template <typename T>
inline void store(T* p, typename Vec<T>::type v) {
  std::memcpy(p, &v, sizeof v);
}

template <typename T>
inline T lane_sum(typename Vec<T>::type v) {
  T s = 0;
  for (int64_t i = 0; i < Vec<T>::n; ++i) s += v[i];
  return s;
}

}  // namespace darenerf_simd
