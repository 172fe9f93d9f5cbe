// Bilinear sampling of stacked feature planes and its adjoint (a scatter-add), for CPU training.
//
// Why: on CPU the backward of F.grid_sample and of F.embedding_bag dominates a training step (the latter sorts
// every index to group duplicates; BENCHMARKS.md, plane sampling). Bilinear sampling is a sparse
// linear map with K = 4 taps per point, so its adjoint is a scatter-add. Here every thread owns a contiguous
// range of table rows and scans all taps, adding only those that fall in its range: no atomics, no private
// copies of the table, and each row accumulates its taps in point order, so results are bit-identical for any
// thread count (training resumes reproducibly). Reference twin: kernels/plane_sampling.py (embedding_bag and
// grid_sample), compared in value and gradient by tests/kernels/test_plane_sampling.py.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace {

// Corners and weights of bilinear interpolation, exactly as plane_sampling._corner_indices computes them. A NaN
// coordinate reads the plane's first texels with NaN weights: its features are NaN (as the coordinate) and it can
// never index outside the table (casting NaN to an integer is undefined behaviour).
template <typename scalar_t>
inline void corners(scalar_t u, scalar_t v, int64_t H, int64_t W, int64_t off, int32_t* idx, scalar_t* w) {
  const bool nan = std::isnan(u) || std::isnan(v);
  if (nan) u = v = scalar_t(-1);
  scalar_t x = (u + 1) * scalar_t(0.5) * scalar_t(W - 1);
  scalar_t y = (v + 1) * scalar_t(0.5) * scalar_t(H - 1);
  x = std::min(std::max(x, scalar_t(0)), scalar_t(W - 1));
  y = std::min(std::max(y, scalar_t(0)), scalar_t(H - 1));
  scalar_t x0 = std::min(std::floor(x), scalar_t(std::max<int64_t>(W - 2, 0)));
  scalar_t y0 = std::min(std::floor(y), scalar_t(std::max<int64_t>(H - 2, 0)));
  scalar_t wx = std::min(std::max(x - x0, scalar_t(0)), scalar_t(1));
  scalar_t wy = std::min(std::max(y - y0, scalar_t(0)), scalar_t(1));
  int64_t xi = int64_t(x0), yi = int64_t(y0);
  int64_t x1 = std::min(xi + 1, W - 1), y1 = std::min(yi + 1, H - 1);
  idx[0] = int32_t(off + yi * W + xi); idx[1] = int32_t(off + yi * W + x1);
  idx[2] = int32_t(off + y1 * W + xi); idx[3] = int32_t(off + y1 * W + x1);
  w[0] = (1 - wx) * (1 - wy); w[1] = wx * (1 - wy); w[2] = (1 - wx) * wy; w[3] = wx * wy;
  if (nan) w[0] = w[1] = w[2] = w[3] = std::numeric_limits<scalar_t>::quiet_NaN();
}

// K planes stacked in one (N, C) table; plane k reads its (u, v) from columns axes[k] of points (P, D), its
// rows start at dims[k][0] and it is dims[k][1] x dims[k][2] (H x W). Returns out (K, P, C) and the corner
// indices (K*P, 4) int32 and weights (K*P, 4) that the backward needs.
template <typename scalar_t>
void sample_kernel(const scalar_t* table, const scalar_t* pts, const int64_t* axes, const int64_t* dims,
                   scalar_t* out, int32_t* idx, scalar_t* w, int64_t K, int64_t P, int64_t D, int64_t C) {
  at::parallel_for(0, K * P, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t q = begin; q < end; ++q) {
      const int64_t k = q / P, p = q % P;
      const scalar_t u = pts[p * D + axes[2 * k]], v = pts[p * D + axes[2 * k + 1]];
      corners<scalar_t>(u, v, dims[3 * k + 1], dims[3 * k + 2], dims[3 * k], idx + 4 * q, w + 4 * q);
      scalar_t* o = out + q * C;
      for (int64_t c = 0; c < C; ++c) o[c] = 0;
      for (int64_t j = 0; j < 4; ++j) {
        const scalar_t wj = w[4 * q + j];
        const scalar_t* row = table + int64_t(idx[4 * q + j]) * C;
        for (int64_t c = 0; c < C; ++c) o[c] += wj * row[c];
      }
    }
  });
}

template <typename scalar_t>
void scatter4_kernel(const scalar_t* grad, const int32_t* idx, const scalar_t* w, scalar_t* out,
                     int64_t Q, int64_t C, int64_t N) {
  const int64_t threads = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), 8));
  const int64_t rows_per = (N + threads - 1) / threads;
  at::parallel_for(0, threads, 1, [&](int64_t tb, int64_t te) {
    for (int64_t t = tb; t < te; ++t) {
      const int64_t r0 = t * rows_per, r1 = std::min(N, r0 + rows_per);
      for (int64_t q = 0; q < Q; ++q) {
        const scalar_t* g = grad + q * C;
        for (int64_t j = 0; j < 4; ++j) {
          const int64_t i = idx[4 * q + j];
          if (i < r0 || i >= r1) continue;
          const scalar_t wj = w[4 * q + j];
          scalar_t* row = out + i * C;
          for (int64_t c = 0; c < C; ++c) row[c] += wj * g[c];
        }
      }
    }
  });
}

void check(const torch::Tensor& t, const char* name, int64_t dim) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.dim() == dim, name, " must have ", dim, " dimensions, got ", t.dim());
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

}  // namespace

std::vector<torch::Tensor> plane_sample(torch::Tensor table, torch::Tensor points, torch::Tensor axes,
                                        torch::Tensor dims) {
  check(table, "table", 2); check(points, "points", 2); check(axes, "axes", 2); check(dims, "dims", 2);
  TORCH_CHECK(points.scalar_type() == table.scalar_type(), "points and table must share a dtype");
  TORCH_CHECK(axes.scalar_type() == torch::kLong && dims.scalar_type() == torch::kLong, "axes/dims must be int64");
  TORCH_CHECK(table.size(0) < (int64_t(1) << 31), "table too large for int32 indices");
  const int64_t K = axes.size(0), P = points.size(0), D = points.size(1), C = table.size(1);
  auto out = torch::empty({K, P, C}, table.options());
  auto idx = torch::empty({K * P, 4}, table.options().dtype(torch::kInt));
  auto w = torch::empty({K * P, 4}, table.options());
  AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "plane_sample", [&] {
    sample_kernel<scalar_t>(table.data_ptr<scalar_t>(), points.data_ptr<scalar_t>(), axes.data_ptr<int64_t>(),
                            dims.data_ptr<int64_t>(), out.data_ptr<scalar_t>(), idx.data_ptr<int32_t>(),
                            w.data_ptr<scalar_t>(), K, P, D, C);
  });
  return {out, idx, w};
}

torch::Tensor plane_sample_backward(torch::Tensor grad, torch::Tensor idx, torch::Tensor w, int64_t num_rows) {
  TORCH_CHECK(grad.dim() == 3 && grad.is_contiguous(), "grad must be a contiguous (K, P, C) tensor");
  check(idx, "idx", 2); check(w, "w", 2);
  const int64_t C = grad.size(2), Q = grad.size(0) * grad.size(1);
  TORCH_CHECK(idx.size(0) == Q, "idx and grad disagree on the number of samples");
  auto out = torch::zeros({num_rows, C}, grad.options());
  AT_DISPATCH_FLOATING_TYPES(grad.scalar_type(), "plane_sample_backward", [&] {
    scatter4_kernel<scalar_t>(grad.data_ptr<scalar_t>(), idx.data_ptr<int32_t>(), w.data_ptr<scalar_t>(),
                              out.data_ptr<scalar_t>(), Q, C, num_rows);
  });
  return out;
}

// Fused pairs: out[k, p] = A_k(points[p, axes_a[k]]) * B_k(points[p, axes_b[k]]) -- HexPlane's "multiply" fusion of
// a spatial plane with its partner (spatio-temporal plane or TensoRF line), both stored in ``table``. Saves the
// corner indices / weights and both factors; the backward scatters g * B into A's rows and g * A into B's.
std::vector<torch::Tensor> plane_pair_sample(torch::Tensor table, torch::Tensor points, torch::Tensor axes_a,
                                             torch::Tensor dims_a, torch::Tensor axes_b, torch::Tensor dims_b) {
  auto a = plane_sample(table, points, axes_a, dims_a);
  auto b = plane_sample(table, points, axes_b, dims_b);
  auto out = a[0] * b[0];
  return {out, a[1], a[2], a[0], b[1], b[2], b[0]};
}

// Forward only (no gradient wanted: evaluation, rendering, occupancy updates): the same products, computed in one
// pass per point from the corner weights held in registers. It writes only ``out``; the autograd path above also
// writes both factors and the corner indices and weights for its backward, then multiplies in a second pass
// (with the shared row tables, renders 1.05-1.45x faster: BENCHMARKS.md, "Rendering: the forward-only path"). Each
// factor sums its four taps in the same order as sample_kernel, so the result is bit-identical to
// plane_pair_sample's (tested).
torch::Tensor plane_pair_sample_forward(torch::Tensor table, torch::Tensor points, torch::Tensor axes_a,
                                        torch::Tensor dims_a, torch::Tensor axes_b, torch::Tensor dims_b) {
  check(table, "table", 2); check(points, "points", 2);
  check(axes_a, "axes_a", 2); check(dims_a, "dims_a", 2); check(axes_b, "axes_b", 2); check(dims_b, "dims_b", 2);
  TORCH_CHECK(points.scalar_type() == table.scalar_type(), "points and table must share a dtype");
  TORCH_CHECK(axes_a.scalar_type() == torch::kLong && dims_a.scalar_type() == torch::kLong &&
              axes_b.scalar_type() == torch::kLong && dims_b.scalar_type() == torch::kLong,
              "axes/dims must be int64");
  TORCH_CHECK(table.size(0) < (int64_t(1) << 31), "table too large for int32 indices");
  const int64_t K = axes_a.size(0), P = points.size(0), D = points.size(1), C = table.size(1);
  TORCH_CHECK(axes_b.size(0) == K && dims_a.size(0) == K && dims_b.size(0) == K, "pairs need K planes per side");
  auto out = torch::empty({K, P, C}, table.options());
  AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "plane_pair_sample_forward", [&] {
    const scalar_t* tab = table.data_ptr<scalar_t>();
    const scalar_t* pts = points.data_ptr<scalar_t>();
    const int64_t* aa = axes_a.data_ptr<int64_t>();
    const int64_t* da = dims_a.data_ptr<int64_t>();
    const int64_t* ab = axes_b.data_ptr<int64_t>();
    const int64_t* db = dims_b.data_ptr<int64_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, K * P, 2048, [&](int64_t begin, int64_t end) {
      for (int64_t q = begin; q < end; ++q) {
        const int64_t k = q / P, p = q % P;
        int32_t ia[4], ib[4];
        scalar_t wa[4], wb[4];
        corners<scalar_t>(pts[p * D + aa[2 * k]], pts[p * D + aa[2 * k + 1]], da[3 * k + 1], da[3 * k + 2],
                          da[3 * k], ia, wa);
        corners<scalar_t>(pts[p * D + ab[2 * k]], pts[p * D + ab[2 * k + 1]], db[3 * k + 1], db[3 * k + 2],
                          db[3 * k], ib, wb);
        const scalar_t* a0 = tab + int64_t(ia[0]) * C; const scalar_t* a1 = tab + int64_t(ia[1]) * C;
        const scalar_t* a2 = tab + int64_t(ia[2]) * C; const scalar_t* a3 = tab + int64_t(ia[3]) * C;
        const scalar_t* b0 = tab + int64_t(ib[0]) * C; const scalar_t* b1 = tab + int64_t(ib[1]) * C;
        const scalar_t* b2 = tab + int64_t(ib[2]) * C; const scalar_t* b3 = tab + int64_t(ib[3]) * C;
        scalar_t* oq = o + q * C;
        for (int64_t c = 0; c < C; ++c) {
          scalar_t a = 0, b = 0;
          a += wa[0] * a0[c]; a += wa[1] * a1[c]; a += wa[2] * a2[c]; a += wa[3] * a3[c];
          b += wb[0] * b0[c]; b += wb[1] * b1[c]; b += wb[2] * b2[c]; b += wb[3] * b3[c];
          oq[c] = a * b;
        }
      }
    });
  });
  return out;
}

torch::Tensor plane_pair_sample_backward(torch::Tensor grad, torch::Tensor idx_a, torch::Tensor w_a,
                                         torch::Tensor val_a, torch::Tensor idx_b, torch::Tensor w_b,
                                         torch::Tensor val_b, int64_t num_rows) {
  TORCH_CHECK(grad.dim() == 3 && grad.is_contiguous(), "grad must be a contiguous (K, P, C) tensor");
  const int64_t C = grad.size(2), Q = grad.size(0) * grad.size(1);
  TORCH_CHECK(idx_a.size(0) == Q && idx_b.size(0) == Q, "indices and grad disagree on the number of samples");
  auto out = torch::zeros({num_rows, C}, grad.options());
  AT_DISPATCH_FLOATING_TYPES(grad.scalar_type(), "plane_pair_sample_backward", [&] {
    const scalar_t* g = grad.data_ptr<scalar_t>();
    const scalar_t* va = val_a.data_ptr<scalar_t>();
    const scalar_t* vb = val_b.data_ptr<scalar_t>();
    const int32_t* ia = idx_a.data_ptr<int32_t>();
    const int32_t* ib = idx_b.data_ptr<int32_t>();
    const scalar_t* wa = w_a.data_ptr<scalar_t>();
    const scalar_t* wb = w_b.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    const int64_t threads = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), 8));
    const int64_t rows_per = (num_rows + threads - 1) / threads;
    at::parallel_for(0, threads, 1, [&](int64_t tb, int64_t te) {
      std::vector<scalar_t> tmp(C);
      for (int64_t t = tb; t < te; ++t) {
        const int64_t r0 = t * rows_per, r1 = std::min(num_rows, r0 + rows_per);
        for (int side = 0; side < 2; ++side) {
          const int32_t* idx = side == 0 ? ia : ib;
          const scalar_t* w = side == 0 ? wa : wb;
          const scalar_t* other = side == 0 ? vb : va;
          for (int64_t q = 0; q < Q; ++q) {
            bool any = false;
            for (int64_t j = 0; j < 4; ++j) {
              const int64_t i = idx[4 * q + j];
              if (i >= r0 && i < r1 && w[4 * q + j] != 0) { any = true; break; }
            }
            if (!any) continue;
            for (int64_t c = 0; c < C; ++c) tmp[c] = g[q * C + c] * other[q * C + c];
            for (int64_t j = 0; j < 4; ++j) {
              const int64_t i = idx[4 * q + j];
              const scalar_t wj = w[4 * q + j];
              if (i < r0 || i >= r1 || wj == 0) continue;
              scalar_t* row = o + i * C;
              for (int64_t c = 0; c < C; ++c) row[c] += wj * tmp[c];
            }
          }
        }
      }
    });
  });
  return out;
}
