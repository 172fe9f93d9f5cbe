// DaReNeRF-S's straight-through mask, forward and backward each in one pass, for CPU training.
//
// Why: the mask runs every step over every coefficient (18 M at the quick LLFF preset's final grid), and each of
// its PyTorch ops (planes/masks.py) is one memory-bound pass of about 10 ms there: the forward's compare and
// select, the backward's two products and sigmoid_backward (BENCHMARKS.md, "DaReNeRF-S's straight-through mask in
// one pass"). Here the forward reads each value and logit once and writes the masked value; the backward reads the
// gradient, the value and the sigmoid (computed by torch, whose vectorised exp this file does not have) once and
// writes both gradients. The arithmetic is the PyTorch path's, op for op (ATen's sigmoid_backward is
// a * (1 - b) * b), so the two agree bit for bit (tests/planes/test_dare.py compares them with MWN's expression).
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <vector>

namespace {
constexpr int64_t kGrain = 16384;  // values per task
}  // namespace

// values, logits: contiguous, same shape and floating dtype. Returns values where logits >= 0, else 0 (a NaN
// logit prunes, as torch.where(logits >= 0, values, 0)).
torch::Tensor straight_through_forward(torch::Tensor values, torch::Tensor logits) {
  TORCH_CHECK(values.device().is_cpu() && logits.device().is_cpu() && values.is_contiguous() &&
              logits.is_contiguous() && values.sizes() == logits.sizes() &&
              values.scalar_type() == logits.scalar_type(), "values and logits: contiguous CPU tensors alike");
  torch::Tensor out = torch::empty_like(values);
  AT_DISPATCH_FLOATING_TYPES(values.scalar_type(), "straight_through_forward", [&] {
    const scalar_t* v = values.data_ptr<scalar_t>();
    const scalar_t* l = logits.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, values.numel(), kGrain, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) o[i] = l[i] >= scalar_t(0) ? v[i] : scalar_t(0);
    });
  });
  return out;
}

// grad, values, soft (= sigmoid(logits)): contiguous, same shape and dtype. Returns {d values = grad * soft,
// d logits = (grad * values) * (1 - soft) * soft}; either is undefined when not asked for.
std::vector<torch::Tensor> straight_through_backward(torch::Tensor grad, torch::Tensor values, torch::Tensor soft,
                                                     bool want_values, bool want_logits) {
  TORCH_CHECK(grad.device().is_cpu() && grad.is_contiguous() && values.is_contiguous() && soft.is_contiguous() &&
              grad.sizes() == values.sizes() && grad.sizes() == soft.sizes() &&
              grad.scalar_type() == values.scalar_type() && grad.scalar_type() == soft.scalar_type(),
              "grad, values and soft: contiguous CPU tensors alike");
  torch::Tensor dv = want_values ? torch::empty_like(grad) : torch::Tensor();
  torch::Tensor dl = want_logits ? torch::empty_like(grad) : torch::Tensor();
  AT_DISPATCH_FLOATING_TYPES(grad.scalar_type(), "straight_through_backward", [&] {
    const scalar_t* g = grad.data_ptr<scalar_t>();
    const scalar_t* v = values.data_ptr<scalar_t>();
    const scalar_t* s = soft.data_ptr<scalar_t>();
    scalar_t* pv = want_values ? dv.data_ptr<scalar_t>() : nullptr;
    scalar_t* pl = want_logits ? dl.data_ptr<scalar_t>() : nullptr;
    at::parallel_for(0, grad.numel(), kGrain, [&](int64_t begin, int64_t end) {
      if (pv != nullptr)
        for (int64_t i = begin; i < end; ++i) pv[i] = g[i] * s[i];
      if (pl != nullptr)
        for (int64_t i = begin; i < end; ++i) {
          const scalar_t t = g[i] * v[i];
          pl[i] = t * (scalar_t(1) - s[i]) * s[i];
        }
    });
  });
  return {dv, dl};
}
