// The native operators' registration (TORCH_LIBRARY): schemas here, implementations in face_ops.cpp (ops.h).

#include <torch/library.h>

#include "ops.h"

TORCH_LIBRARY(hmvfas, m) {
  m.def("depthwise3x3(Tensor rows, Tensor taps, Tensor bias, int size, int stride, int pad_before, int out_size)"
        " -> Tensor");
  m.def("bias_prelu_(Tensor(a!) x, Tensor bias, Tensor slope) -> Tensor(a!)");
  // rows: overwritten (the result is written into it) when ``accumulate`` on a stride-1 block
  m.def("blaze_block(Tensor(a!) rows, Tensor taps, Tensor dw_bias, Tensor pw_weight, Tensor pw_bias, Tensor slope,"
        " int size, int stride, int pad_before, int positions, bool accumulate) -> Tensor");
  m.def("iris_block(Tensor(a!) rows, Tensor reduce_weight, Tensor reduce_bias, Tensor reduce_slope, Tensor taps,"
        " Tensor dw_bias, Tensor expand_weight, Tensor expand_bias, Tensor slope, int size, bool down,"
        " int reduce_positions, int expand_positions, bool accumulate) -> Tensor");
  // a BlazeBlock with PReLU fused per output row, (cin, cout) in (16, 16), (16, 32), (32, 32), (32, 64), (64, 64),
  // (64, 128), (128, 128); never writes ``rows``
  m.def("fused_blaze_block(Tensor rows, Tensor taps, Tensor dw_bias, Tensor pw_weight, Tensor pw_bias,"
        " Tensor slope, int size, int stride, int pad_before) -> Tensor");
  // the whole attention mesh from a packed program (models/attention_native.py): (N, 3, 192, 192) RGB in [0, 1]
  // -> refined landmarks (N, 478, 3) in crop px and the face-presence logits (N,)
  m.def("attention_mesh(Tensor input, Tensor[] params, int[] ints, float[] scalars) -> (Tensor, Tensor)");
  // the BlazeFace short-range detector from a packed program (models/blazeface_native.py): (N, 3, 128, 128) RGB
  // in [-1, 1] -> regressors (N, 896, 16) and logits (N, 896, 1), as models/blazeface.py
  m.def("blazeface(Tensor input, Tensor weights, int[] ints) -> (Tensor, Tensor)");
  // a network input from a uint8 (H, W, 3) BGR frame (crops.cpp, models/crops.py): ``out`` (Ho, Wo, 3) float32 =
  // RGB bilinear samples at the 2x3 map ``matrix`` (output column, row, 1 -> frame x, y) * scale + offset;
  // ``round``: each sample rounded to an integer level first (the uint8 crop cv2 gives)
  m.def("affine_crop(Tensor frame, Tensor(a!) out, float[] matrix, float scale, float offset, bool replicate,"
        " bool round) -> Tensor(a!)");
  // the ISA levels of the kernels (kernels.h): the ones this CPU runs, best first, comma-separated; switch to
  // one ("" keeps the current), returns the level in use
  m.def("runnable_isas() -> str", &hmvfas::op_runnable_isas);
  m.def("select_isa(str level) -> str", &hmvfas::op_select_isa);
}

TORCH_LIBRARY_IMPL(hmvfas, CPU, m) {
  m.impl("depthwise3x3", &hmvfas::op_depthwise3x3);
  m.impl("bias_prelu_", &hmvfas::op_bias_prelu_);
  m.impl("blaze_block", &hmvfas::op_blaze_block);
  m.impl("iris_block", &hmvfas::op_iris_block);
  m.impl("attention_mesh", &hmvfas::op_attention_mesh);
  m.impl("fused_blaze_block", &hmvfas::op_fused_blaze_block);
  m.impl("blazeface", &hmvfas::op_blazeface);
  m.impl("affine_crop", &hmvfas::op_affine_crop);
}
