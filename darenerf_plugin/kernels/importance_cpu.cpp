// ISG / IST importance weights and the temporal median of multi-view video, fused per image row, on all cores.
//
// Why: at the full Plenoptic size (20 cameras x 300 frames x 1352x1014) the weights touch 25 G colour values; the
// NumPy formulas in data/importance.py (the reference twins the tests compare with) allocate a float32 temporary
// per operation and run on one core, about an hour in all. Here one image row of all frames of a tile stays in
// cache while the median (nth_element), the +-S window extremes (van Herk / Gil-Werman: three passes whatever S),
// the per-pixel weight and the running sum along the row (float64, stored float32) are computed; rows are spread
// over torch's intra-op threads. Arithmetic order follows the NumPy twins (float32 weights, float64 row sums).
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <cstdint>
#include <vector>

namespace {

inline void check_tile(const torch::Tensor& f) {
  TORCH_CHECK(f.dtype() == torch::kUInt8 && f.dim() == 4 && f.size(3) == 3 && f.is_contiguous(),
              "frames must be a contiguous (T, H, W, 3) uint8 tensor");
}

}  // namespace

// (T, H, W, 3) uint8 -> (H, W, 3) uint8: the lower temporal median sorted(I)[(T - 1) // 2] of each value
torch::Tensor temporal_median_u8(torch::Tensor frames) {
  check_tile(frames);
  const int64_t T = frames.size(0), H = frames.size(1), K = frames.size(2) * 3;
  auto out = torch::empty({H, frames.size(2), 3}, frames.options());
  const uint8_t* in = frames.data_ptr<uint8_t>();
  uint8_t* o = out.data_ptr<uint8_t>();
  const int64_t k = (T - 1) / 2;
  at::parallel_for(0, H, 1, [&](int64_t rb, int64_t re) {
    std::vector<uint8_t> col(T);
    for (int64_t r = rb; r < re; ++r) {
      for (int64_t j = 0; j < K; ++j) {
        // a 256-bin histogram: T reads and one scan, cheaper than nth_element for uint8
        uint32_t hist[256] = {0};
        for (int64_t t = 0; t < T; ++t) hist[in[(t * H + r) * K + j]]++;
        int64_t seen = 0, v = 0;
        for (; v < 256; ++v) {
          seen += hist[v];
          if (seen > k) break;
        }
        o[r * K + j] = static_cast<uint8_t>(v);
      }
    }
  });
  return out;
}

// ISG of every frame: mean_rgb d^2 / (d^2 + gamma^2), d = (I - M) / 255 (float32); with ``cumulative`` the running
// sums along each row (float64 accumulation, stored float32). (T, H, W, 3), (H, W, 3) -> (T, H, W) float32
torch::Tensor isg_weights(torch::Tensor frames, torch::Tensor median, double gamma, bool cumulative) {
  check_tile(frames);
  TORCH_CHECK(median.dtype() == torch::kUInt8 && median.is_contiguous() && median.numel() == frames[0].numel(),
              "median must be a contiguous (H, W, 3) uint8 tensor");
  const int64_t T = frames.size(0), H = frames.size(1), W = frames.size(2);
  auto out = torch::empty({T, H, W}, frames.options().dtype(torch::kFloat32));
  const uint8_t* in = frames.data_ptr<uint8_t>();
  const uint8_t* med = median.data_ptr<uint8_t>();
  float* o = out.data_ptr<float>();
  const float g2 = static_cast<float>(gamma) * static_cast<float>(gamma);
  at::parallel_for(0, T * H, 1, [&](int64_t b, int64_t e) {
    for (int64_t tr = b; tr < e; ++tr) {
      const int64_t r = tr % H;
      const uint8_t* px = in + tr * W * 3;
      const uint8_t* m = med + r * W * 3;
      float* dst = o + tr * W;
      double run = 0.0;
      for (int64_t x = 0; x < W; ++x) {
        float s = 0.f;
        for (int c = 0; c < 3; ++c) {
          const float d = (static_cast<float>(px[3 * x + c]) - static_cast<float>(m[3 * x + c])) / 255.0f;
          const float d2 = d * d;
          s += d2 / (d2 + g2);
        }
        const float w = s / 3.0f;
        if (cumulative) {
          run += w;
          dst[x] = static_cast<float>(run);
        } else {
          dst[x] = w;
        }
      }
    }
  });
  return out;
}

// IST of frames [t0, t1) of a tile of frames (Tt, H, W, 3): max(alpha, mean_rgb max_{|s| <= S} |I_t - I_{t+s}| / 255)
// over the window clipped to the tile, which equals max(window_max - I, I - window_min); with ``cumulative`` the
// running sums along each row. -> (t1 - t0, H, W) float32
torch::Tensor ist_weights(torch::Tensor frames, int64_t shift, double alpha, int64_t t0, int64_t t1, bool cumulative) {
  check_tile(frames);
  const int64_t T = frames.size(0), H = frames.size(1), W = frames.size(2), K = W * 3;
  TORCH_CHECK(0 <= t0 && t0 <= t1 && t1 <= T && shift >= 1, "bad frame range or shift");
  auto out = torch::empty({t1 - t0, H, W}, frames.options().dtype(torch::kFloat32));
  const uint8_t* in = frames.data_ptr<uint8_t>();
  float* o = out.data_ptr<float>();
  const int64_t size = 2 * shift + 1;
  const int64_t nblocks = (T + 2 * shift + size - 1) / size;
  const int64_t P = nblocks * size;  // padded length: shift copies of the first frame, the frames, copies of the last
  const float a = static_cast<float>(alpha);
  at::parallel_for(0, H, 1, [&](int64_t rb, int64_t re) {
    std::vector<uint8_t> pmax(P * K), smax(P * K), pmin(P * K), smin(P * K);
    std::vector<float> mean(K / 3);
    for (int64_t r = rb; r < re; ++r) {
      auto src = [&](int64_t p) {  // padded time p -> the tile's row r of frame clamp(p - shift)
        const int64_t t = std::min(std::max(p - shift, int64_t(0)), T - 1);
        return in + (t * H + r) * K;
      };
      for (int64_t p = 0; p < P; ++p) {
        const uint8_t* s = src(p);
        uint8_t* mx = &pmax[p * K];
        uint8_t* mn = &pmin[p * K];
        if (p % size == 0) {
          std::copy(s, s + K, mx);
          std::copy(s, s + K, mn);
        } else {
          const uint8_t* px = mx - K;
          const uint8_t* pn = mn - K;
          for (int64_t j = 0; j < K; ++j) {
            mx[j] = std::max(px[j], s[j]);
            mn[j] = std::min(pn[j], s[j]);
          }
        }
      }
      for (int64_t p = P - 1; p >= 0; --p) {
        const uint8_t* s = src(p);
        uint8_t* mx = &smax[p * K];
        uint8_t* mn = &smin[p * K];
        if (p % size == size - 1) {
          std::copy(s, s + K, mx);
          std::copy(s, s + K, mn);
        } else {
          const uint8_t* nx = mx + K;
          const uint8_t* nn = mn + K;
          for (int64_t j = 0; j < K; ++j) {
            mx[j] = std::max(nx[j], s[j]);
            mn[j] = std::min(nn[j], s[j]);
          }
        }
      }
      for (int64_t t = t0; t < t1; ++t) {
        // window of frame t = padded [t, t + size - 1]: the suffix of its first block, the prefix of its last
        const uint8_t* sx = &smax[t * K];
        const uint8_t* sn = &smin[t * K];
        const uint8_t* px = &pmax[(t + size - 1) * K];
        const uint8_t* pn = &pmin[(t + size - 1) * K];
        const uint8_t* v = in + (t * H + r) * K;
        float* dst = o + ((t - t0) * H + r) * W;
        double run = 0.0;
        for (int64_t x = 0; x < W; ++x) {
          float s = 0.f;
          for (int c = 0; c < 3; ++c) {
            const int64_t j = 3 * x + c;
            const uint8_t hi = std::max(sx[j], px[j]), lo = std::min(sn[j], pn[j]);
            s += static_cast<float>(std::max<uint8_t>(hi - v[j], v[j] - lo));
          }
          const float w = std::max(s / 3.0f / 255.0f, a);
          if (cumulative) {
            run += w;
            dst[x] = static_cast<float>(run);
          } else {
            dst[x] = w;
          }
        }
      }
    }
  });
  return out;
}
