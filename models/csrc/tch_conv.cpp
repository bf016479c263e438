// ATen's `convolution_backward` for the tch backends' convolution node
// (models/src/nn/tch/conv.rs). It is the kernel PyTorch's own `ConvolutionBackward0` runs; the
// `tch` crate does not bind it, and reaching it through libtorch's autograd engine costs an
// engine run and a root product per convolution (~15 % of a tiny recon step's backward).
//
// Built by models/build.rs with the `tch` feature, against the headers of the libtorch that
// torch-sys links.

#include <ATen/core/Tensor.h>
#include <ATen/ops/convolution_backward.h>
#include <c10/util/Exception.h>

#include <array>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <optional>

extern "C" {

// `out[i]` gets a new tensor (freed by the `tch` crate's Tensor) for each `mask[i]` set: the
// gradients of the input, the weight and the bias (`bias_len` elements; 0: no bias). Returns 0,
// or 1 after writing libtorch's message into `err` (`err_len` bytes).
int r2e2r_convolution_backward(const at::Tensor *grad, const at::Tensor *input, const at::Tensor *weight,
                               int64_t bias_len, const int64_t *stride, const int64_t *padding,
                               const int64_t *dilation, int transposed, const int64_t *output_padding,
                               int64_t groups, const int *mask, at::Tensor **out, char *err, size_t err_len) {
  try {
    std::array<bool, 3> m{mask[0] != 0, mask[1] != 0, mask[2] != 0};
    std::optional<at::IntArrayRef> bias;
    if (bias_len > 0) {
      bias = at::IntArrayRef(&bias_len, 1);
    }
    auto r = at::convolution_backward(*grad, *input, *weight, bias, at::IntArrayRef(stride, 2),
                                      at::IntArrayRef(padding, 2), at::IntArrayRef(dilation, 2), transposed != 0,
                                      at::IntArrayRef(output_padding, 2), groups, m);
    const at::Tensor *parts[3] = {&std::get<0>(r), &std::get<1>(r), &std::get<2>(r)};
    for (int i = 0; i < 3; ++i) {
      out[i] = (m[i] && parts[i]->defined()) ? new at::Tensor(*parts[i]) : nullptr;
    }
    return 0;
  } catch (const c10::Error &e) {
    std::snprintf(err, err_len, "%s", e.what_without_backtrace());
  } catch (const std::exception &e) {
    std::snprintf(err, err_len, "%s", e.what());
  }
  for (int i = 0; i < 3; ++i) {
    out[i] = nullptr;
  }
  return 1;
}

}  // extern "C"
