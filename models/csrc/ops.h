// The entry points of the native operators (defined in face_ops.cpp, registered in register.cpp: two
// translation units that the build compiles in parallel, the registration's heavy dispatcher headers in one).

#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <string>
#include <tuple>

namespace hmvfas {

at::Tensor op_depthwise3x3(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& bias, int64_t size,
                           int64_t stride, int64_t pad_before, int64_t out_size);
at::Tensor& op_bias_prelu_(at::Tensor& x, const at::Tensor& bias, const at::Tensor& slope);
at::Tensor op_blaze_block(at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                          const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope, int64_t size,
                          int64_t stride, int64_t pad_before, int64_t positions, bool accumulate);
at::Tensor op_iris_block(at::Tensor& rows, const at::Tensor& reduce_weight, const at::Tensor& reduce_bias,
                         const at::Tensor& reduce_slope, const at::Tensor& taps, const at::Tensor& dw_bias,
                         const at::Tensor& expand_weight, const at::Tensor& expand_bias, const at::Tensor& slope,
                         int64_t size, bool down, int64_t reduce_positions, int64_t expand_positions, bool accumulate);
at::Tensor op_fused_blaze_block(const at::Tensor& rows, const at::Tensor& taps, const at::Tensor& dw_bias,
                                const at::Tensor& pw_weight, const at::Tensor& pw_bias, const at::Tensor& slope,
                                int64_t size, int64_t stride, int64_t pad_before);
std::tuple<at::Tensor, at::Tensor> op_attention_mesh(const at::Tensor& input, at::TensorList params,
                                                     at::IntArrayRef ints, c10::ArrayRef<double> scalars);
// the BlazeFace detector from a packed program (blazeface.cpp, models/blazeface_native.py)
std::tuple<at::Tensor, at::Tensor> op_blazeface(const at::Tensor& input, const at::Tensor& weights,
                                                at::IntArrayRef ints);
// a network input from a uint8 BGR frame: bilinear affine crop to float32 RGB * scale + offset (crops.cpp)
at::Tensor& op_affine_crop(const at::Tensor& frame, at::Tensor& out, at::ArrayRef<double> matrix, double scale,
                           double offset, bool replicate, bool round);
std::string op_runnable_isas();
std::string op_select_isa(const std::string& level);

}  // namespace hmvfas
