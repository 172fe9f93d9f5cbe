// Level-1 DTCWT (analysis and synthesis) of planes on CPU, fused per plane.
//
// Why: DaReNeRF decodes every plane by an inverse DTCWT each step, and its backward is the forward transform; in
// PyTorch each pass is a chain of depthwise convolutions, symmetric-padding copies and strided q2c/c2q ops whose
// memory traffic dominates (a 200x200x48 plane: ~34 ms forward + backward). Here one plane at a time goes through
// c2q -> column pass -> row pass (or the reverse) in cache-sized buffers, vectorised along rows. The arithmetic is
// exactly that of wavelets/lowlevel.py level1_analysis / level1_synthesis (same correlation kernels: ``two`` =
// [f0, f1] reversed and centred, ``four`` = [f0, f1/sqrt2, f0/sqrt2, f1/sqrt2]; half-sample symmetric extension;
// q2c band slots ((0, 5), (2, 3), (1, 4)) for lh, hl, hh), which is the reference twin the tests compare with.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <vector>

namespace {

inline int64_t reflect(int64_t i, int64_t n) {
  const int64_t period = 2 * n;
  int64_t m = i % period;
  if (m < 0) m += period;
  return m < n ? m : period - 1 - m;
}

constexpr int64_t kSlots[3][2] = {{0, 5}, {2, 3}, {1, 4}};  // (z1, z2) orientation slots of lh, hl, hh

// out[x] = sum_t c[t] * in[reflect(x - p + t)] for a row of length W (acc: add into out instead of overwrite)
template <typename T>
inline void row_corr(const T* in, T* ext, const T* c, int64_t k, int64_t W, T* out, bool acc) {
  const int64_t p = k / 2;
  // interior copied straight; only the 2p edge samples need the (integer-division) reflection
  for (int64_t i = 0; i < p; ++i) ext[i] = in[reflect(i - p, W)];
  std::copy(in, in + W, ext + p);
  for (int64_t i = W + p; i < W + 2 * p; ++i) ext[i] = in[reflect(i - p, W)];
  if (!acc) for (int64_t x = 0; x < W; ++x) out[x] = 0;
  for (int64_t t = 0; t < k; ++t) {
    const T ct = c[t];
    const T* e = ext + t;
    for (int64_t x = 0; x < W; ++x) out[x] += ct * e[x];
  }
}

// out[y] = sum_t c[t] * in[reflect(y - p + t)] along H for an (H, W) image, one output row at a time
template <typename T>
inline void col_corr_row(const T* in, const T* c, int64_t k, int64_t H, int64_t W, int64_t y, T* out, bool acc) {
  const int64_t p = k / 2;
  if (!acc) for (int64_t x = 0; x < W; ++x) out[x] = 0;
  for (int64_t t = 0; t < k; ++t) {
    const T ct = c[t];
    const T* r = in + reflect(y - p + t, H) * W;
    for (int64_t x = 0; x < W; ++x) out[x] += ct * r[x];
  }
}

template <typename T>
void synthesis_plane(const T* ll, const T* yh, const T* two, const T* four, int64_t k, int64_t H, int64_t W,
                     T* out) {
  const int64_t h = H / 2, w = W / 2, HW = H * W;
  std::vector<T> bands(3 * HW), lo(HW), hi(HW), ext(W + k);
  // c2q (unscaled; 1/sqrt2 is folded into ``four``): (a, b, c, d) = (r1 + r2, i1 + i2, i1 - i2, r2 - r1)
  for (int j = 0; j < 3; ++j) {
    const T* w1 = yh + kSlots[j][0] * h * w * 2;
    const T* w2 = yh + kSlots[j][1] * h * w * 2;
    T* q = bands.data() + j * HW;
    for (int64_t Y = 0; Y < h; ++Y) {
      T* r0 = q + (2 * Y) * W;
      T* r1 = r0 + W;
      for (int64_t X = 0; X < w; ++X) {
        const int64_t o = (Y * w + X) * 2;
        const T a1 = w1[o], b1 = w1[o + 1], a2 = w2[o], b2 = w2[o + 1];
        r0[2 * X] = a1 + a2;
        r0[2 * X + 1] = b1 + b2;
        r1[2 * X] = b1 - b2;
        r1[2 * X + 1] = a2 - a1;
      }
    }
  }
  const T* lh = bands.data();
  const T* hl = bands.data() + HW;
  const T* hh = bands.data() + 2 * HW;
  for (int64_t y = 0; y < H; ++y) {  // column pass: lo = ll*f0 + lh*f1/s2, hi = hl*f0/s2 + hh*f1/s2
    col_corr_row(ll, four + 0 * k, k, H, W, y, lo.data() + y * W, false);
    col_corr_row(lh, four + 1 * k, k, H, W, y, lo.data() + y * W, true);
    col_corr_row(hl, four + 2 * k, k, H, W, y, hi.data() + y * W, false);
    col_corr_row(hh, four + 3 * k, k, H, W, y, hi.data() + y * W, true);
  }
  for (int64_t y = 0; y < H; ++y) {  // row pass: out = lo*f0 + hi*f1
    row_corr(lo.data() + y * W, ext.data(), two, k, W, out + y * W, false);
    row_corr(hi.data() + y * W, ext.data(), two + k, k, W, out + y * W, true);
  }
}

template <typename T>
void analysis_plane(const T* x, const T* two, const T* four, int64_t k, int64_t H, int64_t W, T* ll, T* yh) {
  const int64_t h = H / 2, w = W / 2, HW = H * W;
  std::vector<T> lo(HW), hi(HW), band(W * 2), ext(W + k);
  for (int64_t y = 0; y < H; ++y) {  // row pass: lo = x*f0, hi = x*f1
    row_corr(x + y * W, ext.data(), two, k, W, lo.data() + y * W, false);
    row_corr(x + y * W, ext.data(), two + k, k, W, hi.data() + y * W, false);
  }
  for (int64_t y = 0; y < H; ++y) col_corr_row(lo.data(), four, k, H, W, y, ll + y * W, false);
  // lh = lo*f1/s2, hl = hi*f0/s2, hh = hi*f1/s2, two rows at a time, then q2c into the slots
  const T* srcs[3] = {lo.data(), hi.data(), hi.data()};
  const int kern[3] = {1, 2, 3};
  for (int j = 0; j < 3; ++j) {
    T* z1 = yh + kSlots[j][0] * h * w * 2;
    T* z2 = yh + kSlots[j][1] * h * w * 2;
    for (int64_t Y = 0; Y < h; ++Y) {
      col_corr_row(srcs[j], four + kern[j] * k, k, H, W, 2 * Y, band.data(), false);
      col_corr_row(srcs[j], four + kern[j] * k, k, H, W, 2 * Y + 1, band.data() + W, false);
      const T* r0 = band.data();
      const T* r1 = band.data() + W;
      for (int64_t X = 0; X < w; ++X) {  // z1 = (a - d) + i (b + c), z2 = (a + d) + i (b - c)
        const T a = r0[2 * X], b = r0[2 * X + 1], c = r1[2 * X], d = r1[2 * X + 1];
        const int64_t o = (Y * w + X) * 2;
        z1[o] = a - d;
        z1[o + 1] = b + c;
        z2[o] = a + d;
        z2[o + 1] = b - c;
      }
    }
  }
}

void check_kernels(const torch::Tensor& two, const torch::Tensor& four, const torch::Tensor& ref) {
  TORCH_CHECK(two.dim() == 2 && two.size(0) == 2 && four.dim() == 2 && four.size(0) == 4, "bad kernel shapes");
  TORCH_CHECK(two.size(1) == four.size(1) && two.size(1) % 2 == 1, "kernels must share one odd length");
  TORCH_CHECK(two.is_contiguous() && four.is_contiguous(), "kernels must be contiguous");
  TORCH_CHECK(two.scalar_type() == ref.scalar_type() && four.scalar_type() == ref.scalar_type(), "dtype mismatch");
}

}  // namespace

torch::Tensor dtcwt_l1_synthesis(torch::Tensor ll, torch::Tensor yh, torch::Tensor two, torch::Tensor four) {
  TORCH_CHECK(ll.device().is_cpu() && ll.dim() == 3 && ll.is_contiguous(), "ll must be a contiguous CPU (B, H, W)");
  TORCH_CHECK(yh.dim() == 5 && yh.is_contiguous() && yh.scalar_type() == ll.scalar_type(), "bad yh");
  const int64_t B = ll.size(0), H = ll.size(1), W = ll.size(2);
  TORCH_CHECK(H % 2 == 0 && W % 2 == 0, "level-1 synthesis needs even sizes");
  TORCH_CHECK(yh.size(0) == B && yh.size(1) == 6 && yh.size(2) == H / 2 && yh.size(3) == W / 2 && yh.size(4) == 2,
              "yh must be (B, 6, H/2, W/2, 2)");
  check_kernels(two, four, ll);
  auto out = torch::empty_like(ll);
  const int64_t k = two.size(1);
  AT_DISPATCH_FLOATING_TYPES(ll.scalar_type(), "dtcwt_l1_synthesis", [&] {
    const scalar_t *pll = ll.data_ptr<scalar_t>(), *pyh = yh.data_ptr<scalar_t>();
    const scalar_t *ptwo = two.data_ptr<scalar_t>(), *pfour = four.data_ptr<scalar_t>();
    scalar_t* po = out.data_ptr<scalar_t>();
    at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b)
        synthesis_plane<scalar_t>(pll + b * H * W, pyh + b * 6 * (H / 2) * (W / 2) * 2, ptwo, pfour, k, H, W,
                                  po + b * H * W);
    });
  });
  return out;
}

std::vector<torch::Tensor> dtcwt_l1_analysis(torch::Tensor x, torch::Tensor two, torch::Tensor four) {
  TORCH_CHECK(x.device().is_cpu() && x.dim() == 3 && x.is_contiguous(), "x must be a contiguous CPU (B, H, W)");
  const int64_t B = x.size(0), H = x.size(1), W = x.size(2);
  TORCH_CHECK(H % 2 == 0 && W % 2 == 0, "level-1 analysis needs even sizes");
  check_kernels(two, four, x);
  auto ll = torch::empty_like(x);
  auto yh = torch::empty({B, 6, H / 2, W / 2, 2}, x.options());
  const int64_t k = two.size(1);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "dtcwt_l1_analysis", [&] {
    const scalar_t* px = x.data_ptr<scalar_t>();
    const scalar_t *ptwo = two.data_ptr<scalar_t>(), *pfour = four.data_ptr<scalar_t>();
    scalar_t *pll = ll.data_ptr<scalar_t>(), *pyh = yh.data_ptr<scalar_t>();
    at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b)
        analysis_plane<scalar_t>(px + b * H * W, ptwo, pfour, k, H, W, pll + b * H * W,
                                 pyh + b * 6 * (H / 2) * (W / 2) * 2);
    });
  });
  return {ll, yh};
}
