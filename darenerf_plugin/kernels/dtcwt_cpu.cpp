// Level-1 DTCWT (analysis and synthesis) of planes on CPU, fused per plane.
//
// Why: DaReNeRF decodes every plane by an inverse DTCWT each step, and its backward is the forward transform; in
// PyTorch each pass is a chain of depthwise convolutions, symmetric-padding copies and strided q2c/c2q ops whose
// memory traffic dominates (a 200x200x48 plane: ~34 ms forward + backward). Here one channel at a time goes
// through c2q -> column pass -> row pass (or the reverse) in cache-sized buffers that each thread allocates once.
// The correlations are register-blocked: a block of outputs of a row stays in vector registers while every
// tap of both summed bands is added in, so each output is stored once (not once per tap), and the column and row
// passes of a row run back to back while its intermediate row is in L1 (at the quick video preset's final grid,
// against one pass per tap: decode 1.35x, its backward 1.76x faster, benchmarks/bench_kernel_sources.py). The
// arithmetic is that of wavelets/lowlevel.py
// level1_analysis / level1_synthesis up to the order of the sums (same correlation kernels: ``two`` = [f0, f1]
// reversed and centred, ``four`` = [f0, f1/sqrt2, f0/sqrt2, f1/sqrt2]; half-sample symmetric extension; q2c
// band slots ((0, 5), (2, 3), (1, 4)) for lh, hl, hh), which is the reference twin the tests compare with.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <vector>

namespace {

inline int64_t reflect(int64_t i, int64_t n) {
  // one reflection at most unless the image is narrower than the filter: no integer division per row
  if (i >= 0 && i < n) return i;
  if (i < 0 && i >= -n) return -1 - i;
  if (i >= n && i < 2 * n) return 2 * n - 1 - i;
  const int64_t period = 2 * n;
  int64_t m = i % period;
  if (m < 0) m += period;
  return m < n ? m : period - 1 - m;
}

constexpr int64_t kSlots[3][2] = {{0, 5}, {2, 3}, {1, 4}};  // (z1, z2) orientation slots of lh, hl, hh
using darenerf_simd::Vec;
using darenerf_simd::load;
using darenerf_simd::store;

// FIR filters over rows of W outputs. Tap t of output x reads in[t][x]: for the column pass in[t] is the input
// row y - p + t (reflected), for the row pass the extended row shifted by t. Four vectors of outputs are summed in
// registers over all taps and stored once; the last outputs are one vector ending at W (it overlaps the block
// before and rewrites the same values), rows narrower than a vector go one value at a time.

// out[x] = sum_t a[t] * ia[t][x] + b[t] * ib[t][x]
template <typename T>
inline void fir_sum(const T* const* ia, const T* __restrict__ a, const T* const* ib, const T* __restrict__ b,
                    int64_t k, int64_t W, T* __restrict__ out) {
  using V = typename Vec<T>::type;
  constexpr int64_t n = Vec<T>::n;
  int64_t x0 = 0;
  for (; x0 + 4 * n <= W; x0 += 4 * n) {
    V s0 = {}, s1 = {}, s2 = {}, s3 = {};
    for (int64_t t = 0; t < k; ++t) {
      const T ca = a[t], cb = b[t];
      const T* pa = ia[t] + x0;
      const T* pb = ib[t] + x0;
      // one fused multiply-add per term (a sum of two products added at once costs a third operation)
      s0 += ca * load(pa);
      s1 += ca * load(pa + n);
      s2 += ca * load(pa + 2 * n);
      s3 += ca * load(pa + 3 * n);
      s0 += cb * load(pb);
      s1 += cb * load(pb + n);
      s2 += cb * load(pb + 2 * n);
      s3 += cb * load(pb + 3 * n);
    }
    store(out + x0, s0);
    store(out + x0 + n, s1);
    store(out + x0 + 2 * n, s2);
    store(out + x0 + 3 * n, s3);
  }
  if (W >= n) {
    for (; x0 < W; x0 += n) {
      const int64_t xs = std::min(x0, W - n);
      V s = {};
      for (int64_t t = 0; t < k; ++t) {
        s += a[t] * load(ia[t] + xs);
        s += b[t] * load(ib[t] + xs);
      }
      store(out + xs, s);
    }
  }
  for (int64_t x = x0; x < W; ++x) {
    T s = 0;
    for (int64_t t = 0; t < k; ++t) s += a[t] * ia[t][x] + b[t] * ib[t][x];
    out[x] = s;
  }
}

// oa[x] = sum_t a[t] * in[t][x], ob[x] = sum_t b[t] * in[t][x] (one input, two filters)
template <typename T>
inline void fir_pair(const T* const* in, const T* __restrict__ a, const T* __restrict__ b, int64_t k, int64_t W,
                     T* __restrict__ oa, T* __restrict__ ob) {
  using V = typename Vec<T>::type;
  constexpr int64_t n = Vec<T>::n;
  int64_t x0 = 0;
  for (; x0 + 2 * n <= W; x0 += 2 * n) {
    V a0 = {}, a1 = {}, b0 = {}, b1 = {};
    for (int64_t t = 0; t < k; ++t) {
      const T ca = a[t], cb = b[t];
      const V v0 = load(in[t] + x0), v1 = load(in[t] + x0 + n);
      a0 += ca * v0;
      a1 += ca * v1;
      b0 += cb * v0;
      b1 += cb * v1;
    }
    store(oa + x0, a0);
    store(oa + x0 + n, a1);
    store(ob + x0, b0);
    store(ob + x0 + n, b1);
  }
  if (W >= n) {
    for (; x0 < W; x0 += n) {
      const int64_t xs = std::min(x0, W - n);
      V sa = {}, sb = {};
      for (int64_t t = 0; t < k; ++t) {
        const V v = load(in[t] + xs);
        sa += a[t] * v;
        sb += b[t] * v;
      }
      store(oa + xs, sa);
      store(ob + xs, sb);
    }
  }
  for (int64_t x = x0; x < W; ++x) {
    T s = 0, u = 0;
    for (int64_t t = 0; t < k; ++t) {
      s += a[t] * in[t][x];
      u += b[t] * in[t][x];
    }
    oa[x] = s;
    ob[x] = u;
  }
}

// A row of W values into ext[0, W + 2p) with its half-sample symmetric extension of p values on each side.
template <typename T>
inline void extend(const T* in, int64_t W, int64_t p, T* ext) {
  for (int64_t i = 0; i < p; ++i) ext[i] = in[reflect(i - p, W)];
  std::copy(in, in + W, ext + p);
  for (int64_t i = W + p; i < W + 2 * p; ++i) ext[i] = in[reflect(i - p, W)];
}

// The k taps of a row pass over an extended row: ext + t.
template <typename T>
inline void shifted(const T* ext, int64_t k, const T** taps) {
  for (int64_t t = 0; t < k; ++t) taps[t] = ext + t;
}

// The k rows of an (H, W) image that output row y's column correlation reads, with the symmetric extension.
template <typename T>
inline void tap_rows(const T* img, int64_t H, int64_t W, int64_t y, int64_t k, const T** rows) {
  const int64_t p = k / 2;
  for (int64_t t = 0; t < k; ++t) rows[t] = img + reflect(y - p + t, H) * W;
}

// Working memory of one thread, reused for every channel it transforms.
template <typename T>
struct Work {
  std::vector<T> planes;  // synthesis: c2q bands (3 H W); analysis: row-pass lo, hi (2 H W)
  std::vector<T> rows;    // extended rows and band rows
  std::vector<const T*> taps;
  Work(int64_t n_planes, int64_t n_rows, int64_t k) : planes(n_planes), rows(n_rows), taps(6 * k) {}
};

template <typename T>
void synthesis_plane(const T* ll, const T* yh, const T* two, const T* four, int64_t k, int64_t H, int64_t W,
                     T* out, Work<T>& wk) {
  const int64_t h = H / 2, w = W / 2, HW = H * W, p = k / 2, E = W + 2 * p;
  T* bands = wk.planes.data();
  // c2q (unscaled; 1/sqrt2 is folded into ``four``): (a, b, c, d) = (r1 + r2, i1 + i2, i1 - i2, r2 - r1)
  for (int j = 0; j < 3; ++j) {
    const T* w1 = yh + kSlots[j][0] * h * w * 2;
    const T* w2 = yh + kSlots[j][1] * h * w * 2;
    T* q = bands + j * HW;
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
  const T* lh = bands;
  const T* hl = bands + HW;
  const T* hh = bands + 2 * HW;
  T* lo = wk.rows.data();  // extended rows: the interior at [p, p + W)
  T* hi = lo + E;
  const T** r_ll = wk.taps.data();
  const T** r_lh = r_ll + k;
  const T** r_hl = r_lh + k;
  const T** r_hh = r_hl + k;
  const T** s_lo = r_hh + k;  // the row pass's taps over the extended rows
  const T** s_hi = s_lo + k;
  shifted<T>(lo, k, s_lo);
  shifted<T>(hi, k, s_hi);
  for (int64_t y = 0; y < H; ++y) {
    // column pass of row y: lo = ll*f0 + lh*f1/s2, hi = hl*f0/s2 + hh*f1/s2 ...
    tap_rows(ll, H, W, y, k, r_ll);
    for (int64_t t = 0; t < k; ++t) {  // the other images have the same shape: the same rows, offset
      const int64_t off = r_ll[t] - ll;
      r_lh[t] = lh + off;
      r_hl[t] = hl + off;
      r_hh[t] = hh + off;
    }
    fir_sum(r_ll, four, r_lh, four + k, k, W, lo + p);
    fir_sum(r_hl, four + 2 * k, r_hh, four + 3 * k, k, W, hi + p);
    // ... then its row pass while both rows are in L1: out = lo*f0 + hi*f1
    for (int64_t i = 0; i < p; ++i) {
      lo[i] = lo[p + reflect(i - p, W)];
      hi[i] = hi[p + reflect(i - p, W)];
    }
    for (int64_t i = W + p; i < E; ++i) {
      lo[i] = lo[p + reflect(i - p, W)];
      hi[i] = hi[p + reflect(i - p, W)];
    }
    fir_sum(s_lo, two, s_hi, two + k, k, W, out + y * W);
  }
}

template <typename T>
void analysis_plane(const T* x, const T* two, const T* four, int64_t k, int64_t H, int64_t W, T* ll, T* yh,
                    Work<T>& wk) {
  const int64_t h = H / 2, w = W / 2, HW = H * W, p = k / 2;
  T* lo = wk.planes.data();
  T* hi = lo + HW;
  T* ext = wk.rows.data();
  T* band = ext + W + 2 * p;  // rows 2Y and 2Y + 1 of lh, hl, hh: band + (2 j + parity) W
  const T** r_lo = wk.taps.data();
  const T** r_hi = r_lo + k;
  const T** s_x = r_hi + k;  // the row pass's taps over the extended row
  shifted<T>(ext, k, s_x);
  for (int64_t y = 0; y < H; ++y) {  // row pass: lo = x*f0, hi = x*f1
    extend(x + y * W, W, p, ext);
    fir_pair(s_x, two, two + k, k, W, lo + y * W, hi + y * W);
  }
  for (int64_t y = 0; y < H; ++y) {
    // column pass of row y: ll = lo*f0 and lh = lo*f1/s2 from the same rows, hl = hi*f0/s2 and hh = hi*f1/s2
    tap_rows(lo, H, W, y, k, r_lo);
    for (int64_t t = 0; t < k; ++t) r_hi[t] = hi + (r_lo[t] - lo);
    const int64_t par = y & 1;
    fir_pair(r_lo, four, four + k, k, W, ll + y * W, band + par * W);
    fir_pair(r_hi, four + 2 * k, four + 3 * k, k, W, band + (2 + par) * W, band + (4 + par) * W);
    if (!par) continue;
    const int64_t Y = y / 2;
    for (int j = 0; j < 3; ++j) {  // q2c of rows (2Y, 2Y + 1) into the slots
      T* z1 = yh + kSlots[j][0] * h * w * 2;
      T* z2 = yh + kSlots[j][1] * h * w * 2;
      const T* r0 = band + 2 * j * W;
      const T* r1 = r0 + W;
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
      Work<scalar_t> wk(3 * H * W, 2 * (W + k), k);
      for (int64_t b = b0; b < b1; ++b)
        synthesis_plane<scalar_t>(pll + b * H * W, pyh + b * 6 * (H / 2) * (W / 2) * 2, ptwo, pfour, k, H, W,
                                  po + b * H * W, wk);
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
      Work<scalar_t> wk(2 * H * W, (W + k) + 6 * W, k);
      for (int64_t b = b0; b < b1; ++b)
        analysis_plane<scalar_t>(px + b * H * W, ptwo, pfour, k, H, W, pll + b * H * W,
                                 pyh + b * 6 * (H / 2) * (W / 2) * 2, wk);
    });
  });
  return {ll, yh};
}
