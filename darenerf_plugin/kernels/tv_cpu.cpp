// HexPlane's total variation and its gradient in one pass, for CPU training.
//
// Why: the TV loss runs every step over every plane, and with DaReNeRF's TV on the coefficient maps over four
// times as many values (the level-1 lowpass at full size and 12 subband maps at half size per channel). Its
// PyTorch twin (kernels/regularizers.py) makes about ten passes for value and gradient (two differences, their
// squares and sums, then the same in reverse): on one thread at the quick video preset's final grid the twin's
// coefficient TV took 137 ms a step, this kernel 23 ms, and 17 ms since the loss weight is applied here
// (benchmarks/bench_tv.py; BENCHMARKS.md, "Video rigs: TV on the coefficient maps", "Video rigs at equal time").
// Each row is read once and its gradient written once, in the forward, already scaled by the loss weight; the
// backward hands the saved gradient on as it is (it scales it only when the loss above is scaled again, e.g. by a
// chunk's share). tests/kernels/test_tv_native.py compares it with the twin.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <vector>

// The loops run inside AT_DISPATCH's macro argument, where only the _Pragma operator is allowed; "omp simd" lets
// the compiler vectorise the sums (their order then follows the vector width, fixed per build).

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
        const scalar_t* __restrict__ x0 = p + r * row;
        // a missing neighbour row reads as this row itself: its differences are 0, so no branch per value
        const scalar_t* __restrict__ xu = h > 0 ? x0 - row : x0;
        const scalar_t* __restrict__ xd = h + 1 < H ? x0 + row : x0;
        scalar_t* __restrict__ g0 = g != nullptr ? g + r * row : nullptr;
        double sh = 0, sw = 0;
        _Pragma("omp simd reduction(+ : sh)")
        for (int64_t i = 0; i < row; ++i) {  // (x[h + 1] - x[h])^2, this row's differences to the next
          const scalar_t d = xd[i] - x0[i];
          sh += double(d) * double(d);
        }
        if (W > 1) {  // (x[w + 1] - x[w])^2 within the row, K values apart
          _Pragma("omp simd reduction(+ : sw)")
          for (int64_t i = 0; i < row - K; ++i) {
            const scalar_t d = x0[i + K] - x0[i];
            sw += double(d) * double(d);
          }
        }
        if (g0 != nullptr) {
          _Pragma("omp simd")
          for (int64_t i = 0; i < row; ++i) g0[i] = gh * ((x0[i] - xu[i]) - (xd[i] - x0[i]));
          if (W > 1) {
            // W > 1: the first column's K values, the interior, the last column's K values
            for (int64_t i = 0; i < K; ++i) g0[i] -= gw * (x0[i + K] - x0[i]);  // first column: right only
            _Pragma("omp simd")
            for (int64_t i = K; i < row - K; ++i) g0[i] += gw * ((x0[i] - x0[i - K]) - (x0[i + K] - x0[i]));
            for (int64_t i = row - K; i < row; ++i) g0[i] += gw * (x0[i] - x0[i - K]);  // last column: left only
          }
        }
        part[r] = ch * sh + cw * sw;
      }
    });
  });
  double total = 0;
  for (double v : part) total += v;
  return {torch::full({}, total, x.options()), grad};
}
