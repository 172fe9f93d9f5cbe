// Occupancy-grid lookup of sample points, for CPU training and rendering.
//
// Why: the lookup runs on every sample slot of every ray (about 0.5 M per training batch of a video run, 0.3 M per
// rendered chunk), and its PyTorch twin (models/occupancy.py) makes about fifteen passes over the (N, 3) points and
// their indices (bounds test, scaling, rounding, two clamps, the gather, the mask products). Here each point is
// read once and its answer written once. The arithmetic follows the twin exactly ((x + 1) * 0.5 * (n - 1) in the
// points' precision, rounding half to even as torch.round, the same clamps), so the two agree bit for bit
// (tests/kernels/test_occupancy_native.py compares them, NaN and infinite coordinates included).
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <cmath>

namespace {

template <typename scalar_t>
inline int64_t node(scalar_t u, int64_t n) {
  const scalar_t s = (u + scalar_t(1)) * scalar_t(0.5) * scalar_t(n - 1);
  return std::min(std::max(int64_t(std::nearbyint(s)), int64_t(0)), n - 1);
}

}  // namespace

// grid (X, Y, Z) bool; points (N, 3) in [-1, 1] (outside: unoccupied); valid (N) bool, or an empty tensor for
// "all valid". Returns (N) bool: valid and inside the box and occupied at the nearest grid node.
torch::Tensor occupancy_query(torch::Tensor grid, torch::Tensor points, torch::Tensor valid) {
  TORCH_CHECK(grid.device().is_cpu() && grid.dim() == 3 && grid.scalar_type() == torch::kBool &&
              grid.is_contiguous(), "grid must be a contiguous (X, Y, Z) bool CPU tensor");
  TORCH_CHECK(points.device().is_cpu() && points.dim() == 2 && points.size(1) == 3 && points.is_contiguous(),
              "points must be a contiguous (N, 3) CPU tensor");
  const int64_t N = points.size(0);
  const bool has_valid = valid.numel() > 0;
  TORCH_CHECK(!has_valid || (valid.scalar_type() == torch::kBool && valid.is_contiguous() && valid.numel() == N),
              "valid must be empty or a contiguous bool tensor with one entry per point");
  const int64_t X = grid.size(0), Y = grid.size(1), Z = grid.size(2);
  auto out = torch::empty({N}, points.options().dtype(torch::kBool));
  const bool* g = grid.data_ptr<bool>();
  const bool* v = has_valid ? valid.data_ptr<bool>() : nullptr;
  bool* o = out.data_ptr<bool>();
  AT_DISPATCH_FLOATING_TYPES(points.scalar_type(), "occupancy_query", [&] {
    const scalar_t* p = points.data_ptr<scalar_t>();
    at::parallel_for(0, N, 8192, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        if (v != nullptr && !v[i]) { o[i] = false; continue; }
        const scalar_t a = p[3 * i], b = p[3 * i + 1], c = p[3 * i + 2];
        // written so that NaN fails it, as the twin's (x >= -1) & (x <= 1)
        if (!(a >= -1 && a <= 1 && b >= -1 && b <= 1 && c >= -1 && c <= 1)) { o[i] = false; continue; }
        o[i] = g[(node(a, X) * Y + node(b, Y)) * Z + node(c, Z)];
      }
    });
  });
  return out;
}
