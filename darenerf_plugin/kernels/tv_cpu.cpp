// HexPlane's total variation and its gradient in one pass, for CPU training.
//
// Why: the TV loss runs every step over every plane, and with DaReNeRF's TV on the coefficient maps over four
// times as many values (the level-1 lowpass at full size and 12 subband maps at half size per channel). Its
// PyTorch twin (kernels/regularizers.py) makes about ten passes for value and gradient (two differences, their
// squares and sums, then the same in reverse): on one thread at the quick video preset's final grid the twin's
// coefficient TV took 137 ms a step, this kernel 23 ms, 17 ms since the loss weight is applied here, and 10.5 ms
// since value and gradient are one vectorised pass per row (benchmarks/bench_tv.py, bench_kernel_sources.py;
// BENCHMARKS.md, "Video rigs: TV on the coefficient maps", "Video rigs at equal time", "Vectorised kernels").
// Each row is read once and its gradient written once, in the forward, already scaled by the loss weight; the
// backward hands the saved gradient on as it is (it scales it only when the loss above is scaled again, e.g. by a
// chunk's share). tests/kernels/test_tv_native.py compares it with the twin.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <vector>

namespace {

using darenerf_simd::Vec;
using darenerf_simd::lane_sum;
using darenerf_simd::load;
using darenerf_simd::store;

// One row of the TV, value and gradient in one pass: sh += sum (d[i] - x[i])^2 (the differences to the next row
// d), sw += sum (x[i + K] - x[i])^2 (along W, K values apart; none if W == 1), and if g is given
// g[i] = gh ((x[i] - u[i]) - (d[i] - x[i])) + gw ((x[i] - x[i - K]) - (x[i + K] - x[i])), the width term without
// its missing neighbour in the first and the last column (K values each). The sums run in x's type along the
// row (a row is at most a few hundred values) and are added up in double by the caller.
template <typename T>
inline void tv_row(const T* x, const T* u, const T* d, int64_t row, int64_t K, bool width, T gh, T gw, T* g,
                   double& sh, double& sw) {
  using V = typename Vec<T>::type;
  constexpr int64_t n = Vec<T>::n;
  T h = 0, w = 0;
  auto one = [&](int64_t i) {
    const T dh = d[i] - x[i];
    h += dh * dh;
    T v = gh * ((x[i] - u[i]) - dh);
    if (width) {
      if (i >= K) v += gw * (x[i] - x[i - K]);
      if (i + K < row) {
        const T dw = x[i + K] - x[i];
        w += dw * dw;
        v -= gw * dw;
      }
    }
    if (g != nullptr) g[i] = v;
  };
  const int64_t lo = width ? K : 0, hi = width ? row - K : row;  // the interior: every neighbour exists
  int64_t i = 0;
  for (; i < lo; ++i) one(i);
  V vh = {}, vw = {};
  for (; i + n <= hi; i += n) {
    const V xi = load(x + i), dh = load(d + i) - xi;
    vh += dh * dh;
    V v = gh * ((xi - load(u + i)) - dh);
    if (width) {
      const V dw = load(x + i + K) - xi;
      vw += dw * dw;
      v += gw * ((xi - load(x + i - K)) - dw);
    }
    if (g != nullptr) store(g + i, v);
  }
  h += lane_sum<T>(vh);
  w += lane_sum<T>(vw);
  for (; i < row; ++i) one(i);
  sh = double(h);
  sw = double(w);
}

}  // namespace

// x: contiguous, B * H * W * K values read as (B, H, W, K): differences along H (stride W * K) and along W
// (stride K); K = 1 for a plane (1, C, H, W), 2 for a subband map (1, C, 6, H, W, 2). The loss is
// 2 * weight * (sum dH^2 / nH + width_weight * sum dW^2 / nW), nH and nW the numbers of differences; the loss
// weight is applied here, to the value and the gradient alike, so that autograd's backward has nothing to scale.
// Returns {loss (0-d, x's dtype), d loss / d x (x's shape; undefined unless with_grad)}.
std::vector<torch::Tensor> total_variation_fused(torch::Tensor x, int64_t B, int64_t H, int64_t W, int64_t K,
                                                 double width_weight, double weight, bool with_grad) {
  TORCH_CHECK(x.device().is_cpu() && x.is_contiguous(), "x must be a contiguous CPU tensor");
  TORCH_CHECK(B >= 1 && H >= 1 && W >= 1 && K >= 1 && x.numel() == B * H * W * K,
              "x must hold B * H * W * K values");
  const double ch = H > 1 ? 2.0 * weight / double(B * (H - 1) * W * K) : 0.0;
  const double cw = W > 1 ? 2.0 * weight * width_weight / double(B * H * (W - 1) * K) : 0.0;
  torch::Tensor grad = with_grad ? torch::empty_like(x) : torch::Tensor();
  const int64_t rows = B * H, row = W * K;
  // one partial sum per row, added up in order afterwards: the same loss whatever the thread count
  std::vector<double> part(rows, 0.0);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "total_variation_fused", [&] {
    const scalar_t* p = x.data_ptr<scalar_t>();
    scalar_t* g = with_grad ? grad.data_ptr<scalar_t>() : nullptr;
    const scalar_t gh = scalar_t(2 * ch), gw = scalar_t(2 * cw);
    const int64_t grain = std::max<int64_t>(1, 16384 / std::max<int64_t>(row, 1));  // about 16k values per task
    at::parallel_for(0, rows, grain, [&](int64_t begin, int64_t end) {
      for (int64_t r = begin; r < end; ++r) {
        const int64_t h = r % H;
        const scalar_t* x0 = p + r * row;
        // a missing neighbour row reads as this row itself: its differences are 0, so no branch per value
        const scalar_t* xu = h > 0 ? x0 - row : x0;
        const scalar_t* xd = h + 1 < H ? x0 + row : x0;
        double sh = 0, sw = 0;
        tv_row(x0, xu, xd, row, K, W > 1, gh, gw, g != nullptr ? g + r * row : nullptr, sh, sw);
        part[r] = ch * sh + cw * sw;
      }
    });
  });
  double total = 0;
  for (double v : part) total += v;
  return {torch::full({}, total, x.options()), grad};
}
