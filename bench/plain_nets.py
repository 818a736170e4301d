"""The face networks rebuilt from the project's loaded modules as plain torch modules (``F.conv2d``, max-pool,
PReLU/ReLU, ``grid_sample``), for exporters that want a standard operator graph (ExecuTorch + XNNPACK,
bench/bench_executorch.py).

The project's eager modules (models/blazeface.py, models/attention_mesh.py) run on NHWC rows with fused streams,
per-sample products and in-place accumulation, shaped for torch's per-operator cost on one core; exported, they
become graphs of ``bmm``/``index_select``/views that a delegate cannot take whole. These modules compute the same
functions from copies of the same parameter tensors (contiguous NCHW, as the exporters want them; the loaded
modules are channels_last) the textbook way:

- each BlazeBlock: TFLite 'SAME' pad, 3x3 depthwise ``conv2d``, 1x1 ``conv2d``, the skip (max-pool 2x2/2 on
  stride 2, zero channels appended when the block widens), the activation;
- the stems and the full-frame output convolutions as plain ``conv2d``;
- the attention mesh's crop maths from models/mediapipe_ops.py as they are (``landmarks_to_transform_matrices``,
  ``transform_landmarks``), the crops by one ``grid_sample`` on the NCHW feature map (the same sampling as
  ``transform_tensor_bilinear_rows``), and the refinement merge of models/attention.py.

Inputs are NHWC float32 arrays' tensors ((N, H, W, 3), as the face stage holds them); outputs are those of
``RefinedAttentionMesh`` (landmarks (N, 478, 3) crop px, presence logits (N,)) and of ``BlazeFace`` (regressors
(N, 896, 16), logits (N, 896, 1)).
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from models import attention_mesh as am
from models.attention import merge_refinement, refinement_sources
from models.blazeface import _HEAD_8_AFTER_BLOCK, BlazeFace
from models.layers import BlazeBlock, SameConv2d
from models.mediapipe_ops import landmarks_to_transform_matrices


def _own(t: torch.Tensor | None) -> torch.Tensor | None:
    """A contiguous (NCHW) frozen copy of a parameter of the loaded module (None stays None)."""
    return None if t is None else nn.Parameter(t.detach().clone(memory_format=torch.contiguous_format), False)


class PlainConv(nn.Module):
    """A ``SameConv2d`` (or any Conv2d with TFLite 'SAME' padding) as ``F.pad`` + VALID ``conv2d``."""

    def __init__(self, same: SameConv2d) -> None:
        super().__init__()
        self.weight = _own(same.conv.weight)
        self.bias = _own(same.conv.bias)
        self.pad = same.tf_pad
        self.stride = same.stride
        self.groups = same.groups

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if any(self.pad):
            x = F.pad(x, self.pad)
        return F.conv2d(x, self.weight, self.bias, self.stride, 0, 1, self.groups)


class PlainBlock(nn.Module):
    """A ``BlazeBlock`` on NCHW tensors with plain operators."""

    def __init__(self, block: BlazeBlock) -> None:
        super().__init__()
        self.dw = PlainConv(block.dw)
        self.pw_weight = _own(block.pw.weight)
        self.pw_bias = _own(block.pw.bias)
        self.act = block.act
        self.stride = block.stride
        self.widen = block.cout - block.cin

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.conv2d(self.dw(x), self.pw_weight, self.pw_bias)
        skip = F.max_pool2d(x, 2, 2) if self.stride == 2 else x
        if self.widen:
            skip = F.pad(skip, (0, 0, 0, 0, 0, self.widen))
        out: torch.Tensor = self.act(h + skip)
        return out


def _chain(blocks: nn.ModuleList | list[BlazeBlock]) -> nn.Sequential:
    return nn.Sequential(*(PlainBlock(cast(BlazeBlock, b)) for b in blocks))


def _conv(conv: nn.Conv2d) -> nn.Conv2d:
    """A plain VALID Conv2d with a copy of ``conv``'s parameters (1x1 layers, full-frame output layers)."""
    out = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, bias=conv.bias is not None)
    out.weight = cast(nn.Parameter, _own(conv.weight))
    out.bias = cast(nn.Parameter | None, _own(conv.bias))
    return out.requires_grad_(False)


class PlainPointHead(nn.Module):
    """An attention-mesh ``_PointHead``: blocks, 1x1 reduce + PReLU, the narrow block, the full-frame output."""

    def __init__(self, head: am._PointHead) -> None:
        super().__init__()
        self.blocks = _chain(head.blocks)
        self.reduce = _conv(head.reduce)
        self.reduce_act = head.reduce_act
        self.narrow = PlainBlock(head.narrow)
        self.out = _conv(head.out)

    def narrow_out(self, x: torch.Tensor) -> torch.Tensor:
        return cast(torch.Tensor, self.narrow(self.reduce_act(self.reduce(self.blocks(x)))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return cast(torch.Tensor, self.out(self.narrow_out(x))).flatten(1)


def crops_grid_sample(features: torch.Tensor, matrices: torch.Tensor, crop: int) -> torch.Tensor:
    """TransformTensorBilinear v2 of NCHW ``features`` (N, C, H, W) through (N, R, 4, 4) matrices -> (N*R, C,
    crop, crop), crop r of sample n at row n*R + r (the sampling of
    ``models.mediapipe_ops.transform_tensor_bilinear_rows``, on NCHW)."""
    n, regions = matrices.shape[:2]
    c, in_h, in_w = features.shape[1:]
    dev, dt = features.device, features.dtype
    v, u = torch.meshgrid(
        torch.arange(crop, device=dev, dtype=dt) + 0.5, torch.arange(crop, device=dev, dtype=dt) + 0.5, indexing="ij"
    )
    uv1 = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)  # (3, P)
    t = torch.matmul(matrices[:, :, :2][..., [0, 1, 3]], uv1) - 0.5  # (N, R, 2, P) pixel-index coordinates
    size = torch.tensor([in_w - 1, in_h - 1], device=dev, dtype=dt).view(1, 1, 2, 1)
    inside = ((t >= 0) & (t <= size)).all(2)  # (N, R, P)
    grid = (t * (2.0 / size) - 1).transpose(2, 3).reshape(n, regions * crop, crop, 2)
    out = F.grid_sample(features, grid, mode="bilinear", padding_mode="zeros", align_corners=True)  # (N, C, R*c, c)
    out = out.view(n, c, regions, crop * crop) * inside.view(n, 1, regions, -1).to(dt)
    return out.transpose(1, 2).reshape(n * regions, c, crop, crop)


class PlainAttentionMesh(nn.Module):
    """The refined attention mesh (``RefinedAttentionMesh`` of models/attention.py) with plain operators:
    (N, 192, 192, 3) RGB in [0, 1] -> (N, 478, 3) landmarks in crop px, presence logits (N,)."""

    def __init__(self, mesh: am.AttentionMesh) -> None:
        super().__init__()
        self.stem = PlainConv(mesh.stem)
        self.stem_act = mesh.stem_act
        self.head_blocks = _chain(list(mesh.backbone)[: am.FEATURE_BLOCKS])
        self.tail_blocks = _chain(list(mesh.backbone)[am.FEATURE_BLOCKS :])
        self.mesh_head = PlainPointHead(mesh.mesh_head)
        self.face_flag = _conv(mesh.face_flag)
        self.lips = PlainPointHead(mesh.lips)
        self.eye_trunks = nn.ModuleList(_chain(eye.trunk) for eye in (mesh.right_eye, mesh.left_eye))
        self.eye_heads = nn.ModuleList(
            PlainPointHead(h) for eye in (mesh.right_eye, mesh.left_eye) for h in (eye.contour, eye.iris)
        )
        self.subsets = mesh.subsets
        self.rotation_left = mesh.rotation_left
        self.rotation_right = mesh.rotation_right
        self.point_scale = mesh.point_scale
        sources, lids = refinement_sources()
        self.sources: torch.Tensor
        self.register_buffer("sources", sources, persistent=False)
        self.lids: torch.Tensor
        self.register_buffer("lids", lids, persistent=False)

    def forward(self, x_nhwc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = x_nhwc.shape[0]
        x = x_nhwc.permute(0, 3, 1, 2)
        features = self.head_blocks(self.stem_act(self.stem(x)))  # (N, 32, 48, 48)
        narrow = self.mesh_head.narrow_out(self.tail_blocks(features))
        mesh = self.mesh_head.out(narrow).view(n, am.NUM_MESH, 3)
        flag = self.face_flag(narrow).view(n)
        matrices = landmarks_to_transform_matrices(
            mesh * am.LANDMARK_TO_FEATURE,
            self.subsets,
            self.rotation_left,
            self.rotation_right,
            (am.CROP_SIZE, am.CROP_SIZE),
            (am.CROP_SCALE, am.CROP_SCALE),
        )
        crops = crops_grid_sample(features, matrices, am.CROP_SIZE).view(n, 3, -1, am.CROP_SIZE, am.CROP_SIZE)
        lips = self.lips(crops[:, 0])
        right = cast(nn.Sequential, self.eye_trunks[0])(crops[:, 1])
        left = cast(nn.Sequential, self.eye_trunks[1])(crops[:, 2])
        heads = [cast(PlainPointHead, h) for h in self.eye_heads]
        points = [lips, heads[0](right), heads[1](right), heads[2](left), heads[3](left)]
        out = am.AttentionMesh._outputs(n, mesh, flag, matrices * self.point_scale, points)
        return merge_refinement(out, self.sources, self.lids), flag


class PlainBlazeFace(nn.Module):
    """BlazeFace short range with plain operators: (N, 128, 128, 3) RGB in [-1, 1] -> regressors (N, 896, 16),
    logits (N, 896, 1) (``BlazeFace``'s outputs)."""

    def __init__(self, net: BlazeFace) -> None:
        super().__init__()
        self.stem = PlainConv(net.stem)
        self.blocks8 = _chain(list(net.blocks)[: _HEAD_8_AFTER_BLOCK + 1])
        self.blocks16 = _chain(list(net.blocks)[_HEAD_8_AFTER_BLOCK + 1 :])
        self.classifier_8 = _conv(net.classifier_8)
        self.regressor_8 = _conv(net.regressor_8)
        self.classifier_16 = _conv(net.classifier_16)
        self.regressor_16 = _conv(net.regressor_16)

    def forward(self, x_nhwc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = x_nhwc.shape[0]
        h8 = self.blocks8(F.relu(self.stem(x_nhwc.permute(0, 3, 1, 2))))
        h16 = self.blocks16(h8)

        def nhwc(conv: nn.Module, h: torch.Tensor, width: int) -> torch.Tensor:
            return cast(torch.Tensor, conv(h)).permute(0, 2, 3, 1).reshape(n, -1, width)

        regressors = torch.cat((nhwc(self.regressor_8, h8, 16), nhwc(self.regressor_16, h16, 16)), dim=1)
        logits = torch.cat((nhwc(self.classifier_8, h8, 1), nhwc(self.classifier_16, h16, 1)), dim=1)
        return regressors, logits
