"""Read the constant weights of a TFLite flatbuffer with the pure-Python ``tflite`` schema package
(no interpreter, no TensorFlow). Used by the converter only; run time never imports this module.

Weights are keyed by the name of the op output they produce ("conv2d_3",
"depthwise_conv2d_3", "p_re_lu_3") and returned in torch layout, float32:
CONV_2D kernels OHWI -> OIHW, DEPTHWISE_CONV_2D 1xHxWxC -> Cx1xHxW, PRELU alpha [1,1,C] -> (C,).
FLOAT16 constants (behind DEQUANTIZE ops) are cast to float32.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from models.errors import ModelError

_DTYPES = {0: np.float32, 1: np.float16, 2: np.int32, 9: np.int8, 3: np.uint8, 4: np.int64}


@dataclass(frozen=True)
class LayerWeights:
    op: str  # "CONV_2D", "DEPTHWISE_CONV_2D" or "PRELU"
    weight: np.ndarray  # torch layout, float32
    bias: np.ndarray | None  # (C,) float32, None for PRELU


def _builtin_names() -> dict[int, str]:
    # lazy: loads the tflite package (heavy, optional)
    import tflite

    return {v: k for k, v in vars(tflite.BuiltinOperator).items() if not k.startswith("_") and isinstance(v, int)}


def _ops(buf: bytes) -> tuple[Any, Any, list[tuple[str, Any]]]:
    """(model, subgraph 0, [(builtin op name, op)] in graph order) of a TFLite flatbuffer."""
    # lazy: loads the tflite package (heavy, optional)
    import tflite

    model = tflite.Model.GetRootAsModel(buf, 0)
    graph = model.Subgraphs(0)
    names = _builtin_names()
    ops = []
    for k in range(graph.OperatorsLength()):
        op = graph.Operators(k)
        code = model.OperatorCodes(op.OpcodeIndex())
        ops.append((names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?"), op))
    return model, graph, ops


def read_layers(buf: bytes) -> dict[str, LayerWeights]:
    """All conv / depthwise / PReLU weights of subgraph 0, keyed by op output name."""
    # lazy: loads the tflite package (heavy, optional)
    import tflite

    try:
        model = tflite.Model.GetRootAsModel(buf, 0)
        graph = model.Subgraphs(0)
    except Exception as exc:  # corrupt flatbuffer
        raise ModelError(f"cannot parse TFLite model: {exc}") from exc
    names = _builtin_names()

    def op_name(op: tflite.Operator) -> str:
        code = model.OperatorCodes(op.OpcodeIndex())
        return names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")

    def tensor_name(i: int) -> str:
        return str(graph.Tensors(i).Name().decode())

    # DEQUANTIZE output tensor index -> its FLOAT16 input tensor index
    dequantized: dict[int, int] = {}
    for k in range(graph.OperatorsLength()):
        op = graph.Operators(k)
        if op_name(op) == "DEQUANTIZE":
            dequantized[op.Outputs(0)] = op.Inputs(0)

    def constant(i: int) -> np.ndarray:
        i = dequantized.get(i, i)
        t = graph.Tensors(i)
        dtype = _DTYPES.get(t.Type())
        raw = model.Buffers(t.Buffer()).DataAsNumpy()
        if dtype is None or isinstance(raw, int):
            raise ModelError(f"TFLite tensor {tensor_name(i)!r} is not a supported constant (type {t.Type()})")
        shape = tuple(int(d) for d in t.ShapeAsNumpy())
        return np.frombuffer(raw.tobytes(), dtype=dtype).reshape(shape).astype(np.float32)

    layers: dict[str, LayerWeights] = {}
    for k in range(graph.OperatorsLength()):
        op = graph.Operators(k)
        kind = op_name(op)
        if kind not in ("CONV_2D", "DEPTHWISE_CONV_2D", "PRELU"):
            continue
        out = tensor_name(op.Outputs(0))
        w = constant(op.Inputs(1))
        if kind == "CONV_2D":
            layers[out] = LayerWeights(kind, np.ascontiguousarray(w.transpose(0, 3, 1, 2)), constant(op.Inputs(2)))
        elif kind == "DEPTHWISE_CONV_2D":
            layers[out] = LayerWeights(kind, np.ascontiguousarray(w.transpose(3, 0, 1, 2)), constant(op.Inputs(2)))
        else:
            layers[out] = LayerWeights(kind, np.ascontiguousarray(w.reshape(-1)), None)
    return layers


def channel_paddings(buf: bytes) -> list[list[list[int]]]:
    """The paddings tensors of every PAD op (NHWC [[before, after]] per axis), to check the ported graph's
    assumption that PAD only appends zero channels."""
    model, graph, ops = _ops(buf)
    result = []
    for name, op in ops:
        if name != "PAD":
            continue
        t = graph.Tensors(op.Inputs(1))
        raw = model.Buffers(t.Buffer()).DataAsNumpy()
        result.append(np.frombuffer(raw.tobytes(), dtype=_DTYPES[t.Type()]).reshape(4, 2).tolist())
    return result


def custom_ops(buf: bytes) -> list[tuple[str, int, dict[str, Any]]]:
    """(custom code, operator version, flexbuffer options) of every CUSTOM op of subgraph 0, in graph order."""
    # lazy: loads flatbuffers (heavy, optional)
    from flatbuffers import flexbuffers

    model, _, ops = _ops(buf)
    result = []
    for name, op in ops:
        if name != "CUSTOM":
            continue
        code = model.OperatorCodes(op.OpcodeIndex())
        raw = bytes(op.CustomOptionsAsNumpy()) if op.CustomOptionsLength() else b""
        options = flexbuffers.Loads(raw) if raw else {}
        result.append((code.CustomCode().decode(), int(code.Version()), dict(options)))
    return result


def mul_constants(buf: bytes) -> list[np.ndarray]:
    """The constant (second) operand of every MUL op, float32 (FLOAT16 behind DEQUANTIZE cast)."""
    model, graph, ops = _ops(buf)
    dequantized = {op.Outputs(0): op.Inputs(0) for name, op in ops if name == "DEQUANTIZE"}
    result = []
    for name, op in ops:
        if name != "MUL":
            continue
        t = graph.Tensors(dequantized.get(op.Inputs(1), op.Inputs(1)))
        raw = model.Buffers(t.Buffer()).DataAsNumpy()
        if isinstance(raw, int):
            raise ModelError(f"MUL operand {t.Name().decode()!r} is not a constant")
        result.append(np.frombuffer(raw.tobytes(), dtype=_DTYPES[t.Type()]).astype(np.float32))
    return result
