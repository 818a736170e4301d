"""MediaPipe's attention face mesh (face_landmark_with_attention.tflite, mediapipe 0.10.21) as a torch module.

One 192x192 network that MediaPipe's ``face_mesh`` runs with ``refine_landmarks=True``: the FaceMesh backbone
and mesh head (468 points) plus three attention sub-networks. Each sub-network gets a 16x16 crop of the
48x48x32 feature map after the third backbone block, taken around a subset of the predicted mesh points
(``Landmarks2TransformMatrix`` + ``TransformTensorBilinear``, models/mediapipe_ops.py), and predicts 2-D points
that ``TransformLandmarks`` maps back into the 192-px input:

- lips: 80 points, the mesh indices of ``LIPS_TO_MESH``;
- the eye on the image left (the subject's right eye, mesh points 33-133): 71 contour points
  (``RIGHT_EYE_CONTOUR_TO_MESH`` of models/types.py) and 5 iris points (centre, then four rim points);
- the eye on the image right (the subject's left eye, 362-263): the same.

MediaPipe calls the image-left eye "left"; this code names eyes by the subject (as models/types.py does), so
``right_eye`` here is MediaPipe's ``output_left_eye``.

Input: (N, 3, 192, 192) float32 RGB in [0, 1] (any batch size N). ``forward`` returns an ``AttentionOutputs``
of tensors, all in 192-px crop pixels: mesh (N, 468, 3), lips (N, 80, 2), right/left eye (N, 71, 2),
right/left iris (N, 5, 2), and the face-presence logit (N,).
"""

from __future__ import annotations

from typing import NamedTuple, cast

import torch
from torch import nn

from models.facemesh import _BACKBONE
from models.layers import BlazeBlock, FullFrameConv, Pointwise, SameConv2d, linear_act, stem_rows
from models.mediapipe_ops import landmarks_to_transform_matrices, transform_landmarks, transform_tensor_bilinear_rows
from models.streams import StreamBlocks, StreamHeads
from models.types import LEFT_EYE_CONTOUR_TO_MESH, RIGHT_EYE_CONTOUR_TO_MESH
from models.types import LIPS_TO_MESH as LIPS_TO_MESH

INPUT_SIZE = 192
NUM_MESH = 468
NUM_LIPS = 80
NUM_EYE = 71
NUM_IRIS = 5
FEATURE_SIZE = 48  # side of the feature map the attention crops sample (after backbone block 2)
FEATURE_BLOCKS = 3  # backbone blocks before the feature tap
CROP_SIZE = 16  # side of each attention crop
LANDMARK_TO_FEATURE = 0.25  # mesh px (192) -> feature px (48): the graph's multiply_by_constant
CROP_SCALE = 1.5  # Landmarks2TransformMatrix scale_x = scale_y
# TransformLandmarks runs on the crop matrix times this constant (elementwise): the sub-networks' points are in
# 64-px crop units, so the translation column is scaled from feature px back to 192-px input px.
SUBNET_POINT_SCALE = 4.0

# MediaPipe's LandmarksRefinementCalculator tables (tensors_to_face_landmarks_with_attention.pbtxt); the same
# lists are the Landmarks2TransformMatrix subsets in the model (checked by the converter). Lips: lower outer
# (corner to corner, 11), upper outer without corners (9), lower inner (11), upper inner (9), lower semi-outer
# (11), upper semi-outer (9), lower semi-inner (11), upper semi-inner (9).
# (left, right) rotation landmarks of the three crops: lips corners, image-left eye corners, image-right eye
LIPS_ROTATION = (61, 291)
RIGHT_EYE_ROTATION = (33, 133)
LEFT_EYE_ROTATION = (362, 263)

# (cin, cout, stride, input size) of the blocks after the 16x16x32 crop, down to 2x2x128
_TRUNK: tuple[tuple[int, int, int, int], ...] = (
    (32, 32, 1, 16),
    (32, 32, 1, 16),
    (32, 64, 2, 16),
    (64, 64, 1, 8),
    (64, 64, 1, 8),
    (64, 128, 2, 8),
)
_BRANCH: tuple[tuple[int, int, int, int], ...] = (
    (128, 128, 1, 4),
    (128, 128, 1, 4),
    (128, 128, 2, 4),
    (128, 128, 1, 2),
    (128, 128, 1, 2),
)


class AttentionOutputs(NamedTuple):
    mesh: torch.Tensor  # (N, 468, 3) crop px
    lips: torch.Tensor  # (N, 80, 2)
    right_eye: torch.Tensor  # (N, 71, 2) subject's right eye (image left; MediaPipe's "left eye")
    left_eye: torch.Tensor  # (N, 71, 2)
    right_iris: torch.Tensor  # (N, 5, 2)
    left_iris: torch.Tensor  # (N, 5, 2)
    presence_logit: torch.Tensor  # (N,)


def _blocks(spec: tuple[tuple[int, int, int, int], ...], consume_first: bool) -> nn.ModuleList:
    return nn.ModuleList(
        BlazeBlock(ci, co, s, n, "prelu", consume_input=consume_first or i > 0) for i, (ci, co, s, n) in enumerate(spec)
    )


def _run(blocks: nn.ModuleList, rows: torch.Tensor) -> torch.Tensor:
    for block in blocks:
        rows = cast(BlazeBlock, block).rows(rows)
    return rows


class _PointHead(nn.Module):
    """Blocks, 1x1 to 32 + PReLU, a 32-channel block, then a VALID convolution over the whole final map."""

    def __init__(self, spec: tuple[tuple[int, int, int, int], ...], out: int, consume_first: bool) -> None:
        super().__init__()
        self.blocks = _blocks(spec, consume_first)
        width, size = spec[-1][1], spec[-1][3] // spec[-1][2]
        self.reduce = Pointwise(width, 32, size * size)  # per sample (few rows): batch-invariant
        self.reduce_act = nn.PReLU(32)
        self.narrow = BlazeBlock(32, 32, 1, size, "prelu", consume_input=True)
        self.out = FullFrameConv(32, out, size)
        self.native = False  # native bias + PReLU after the reduce step (models.native.enable)

    def narrow_rows(self, rows: torch.Tensor) -> torch.Tensor:
        rows = _run(self.blocks, rows)
        reduced = linear_act(self.reduce, rows, self.reduce_act, self.native and rows.device.type == "cpu")
        return self.narrow.rows(reduced)

    def forward(self, rows: torch.Tensor) -> torch.Tensor:
        return self.out.rows(self.narrow_rows(rows))


class _EyeHead(nn.Module):
    """A shared trunk to 4x4x128, then an eye-contour head (71 points) and an iris head (5 points)."""

    def __init__(self) -> None:
        super().__init__()
        self.trunk = _blocks(_TRUNK, consume_first=True)
        self.contour = _PointHead(_BRANCH, 2 * NUM_EYE, consume_first=False)  # the trunk output feeds both heads
        self.iris = _PointHead(_BRANCH, 2 * NUM_IRIS, consume_first=False)

    def forward(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        trunk = _run(self.trunk, rows)
        return self.contour(trunk), self.iris(trunk)


class AttentionMesh(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.stem = SameConv2d(3, 16, 3, 2, INPUT_SIZE)
        self.stem_act = nn.PReLU(16)
        # the output of block 2 is also the attention crops' feature map: block 3 must not overwrite it
        self.backbone = nn.ModuleList(
            BlazeBlock(ci, co, s, n, "prelu", consume_input=i != FEATURE_BLOCKS)
            for i, (ci, co, s, n) in enumerate(_BACKBONE)
        )
        self.mesh_head = _PointHead(
            ((128, 128, 2, 6), (128, 128, 1, 3), (128, 128, 1, 3)), 3 * NUM_MESH, consume_first=True
        )
        self.face_flag = FullFrameConv(32, 1, 3)
        self.lips = _PointHead(_TRUNK + _BRANCH, 2 * NUM_LIPS, consume_first=True)
        self.right_eye = _EyeHead()
        self.left_eye = _EyeHead()
        self.native = False  # native stem bias + PReLU (models.native.enable)
        self.fused = True  # the sub-networks as fused streams (False: one by one; same results)

        # the three crops' subsets, padded to one length by repeating their first index (bounds unchanged)
        subsets = [LIPS_TO_MESH, RIGHT_EYE_CONTOUR_TO_MESH, LEFT_EYE_CONTOUR_TO_MESH]
        width = max(len(x) for x in subsets)
        self.subsets: torch.Tensor
        self.register_buffer(
            "subsets", torch.tensor([list(x) + [x[0]] * (width - len(x)) for x in subsets]), persistent=False
        )
        rotations = (LIPS_ROTATION, RIGHT_EYE_ROTATION, LEFT_EYE_ROTATION)
        self.rotation_left: torch.Tensor
        self.register_buffer("rotation_left", torch.tensor([r[0] for r in rotations]), persistent=False)
        self.rotation_right: torch.Tensor
        self.register_buffer("rotation_right", torch.tensor([r[1] for r in rotations]), persistent=False)
        # the sub-networks as fused streams (models/streams.py): crops (lips, right eye, left eye) through the
        # three trunks, then five branches (lips, right contour, right iris, left contour, left iris)
        trunks = [list(self.lips.blocks)[: len(_TRUNK)], list(self.right_eye.trunk), list(self.left_eye.trunk)]
        branches = [list(self.lips.blocks)[len(_TRUNK) :]] + [
            list(h.blocks) for eye in (self.right_eye, self.left_eye) for h in (eye.contour, eye.iris)
        ]
        heads = [self.lips] + [h for eye in (self.right_eye, self.left_eye) for h in (eye.contour, eye.iris)]
        self.stream_trunks = StreamBlocks(cast(list[list[BlazeBlock]], trunks))
        self.stream_branches = StreamBlocks(cast(list[list[BlazeBlock]], branches))
        self.stream_heads = StreamHeads(
            [(h.reduce, h.reduce_act) for h in heads],
            [h.narrow for h in heads],
            [h.out for h in heads],
        )
        trunk_width = _TRUNK[-1][1]
        branch_of_trunk = [0, 1, 1, 2, 2]  # the trunk feeding each branch
        self.branch_channels: torch.Tensor
        self.register_buffer(
            "branch_channels",
            torch.cat([torch.arange(t * trunk_width, (t + 1) * trunk_width) for t in branch_of_trunk]),
            persistent=False,
        )
        self.register_load_state_dict_post_hook(  # type: ignore[no-untyped-call]
            lambda module, _keys: module.refresh_streams()
        )

    def refresh_streams(self) -> None:
        """Rebuild the fused stream weights from the sub-networks' parameters (after load_state_dict)."""
        for m in (self.stream_trunks, self.stream_branches, self.stream_heads):
            m.refresh()
        point_scale = torch.ones(4, 4)
        point_scale[:2, 2:] = SUBNET_POINT_SCALE
        point_scale[2:, :2] = 1.0 / SUBNET_POINT_SCALE
        self.point_scale: torch.Tensor
        self.register_buffer("point_scale", point_scale, persistent=False)

    def crop_matrices(self, mesh: torch.Tensor) -> torch.Tensor:
        """(N, 468, 3) mesh in crop px -> (N, 3, 4, 4) crop matrices (lips, right eye, left eye) in feature px."""
        return landmarks_to_transform_matrices(
            mesh * LANDMARK_TO_FEATURE,
            self.subsets,
            self.rotation_left,
            self.rotation_right,
            (CROP_SIZE, CROP_SIZE),
            (CROP_SCALE, CROP_SCALE),
        )

    def forward(self, x: torch.Tensor) -> AttentionOutputs:
        n = x.shape[0]
        x = x.contiguous(memory_format=torch.channels_last)
        h = stem_rows(self.stem, self.stem_act, x, self.native)  # (N*96*96, 16) NHWC rows from here on
        features = h
        for i, block in enumerate(self.backbone):
            h = cast(BlazeBlock, block).rows(h)
            if i == FEATURE_BLOCKS - 1:
                features = h  # (N*48*48, 32)
        narrow = self.mesh_head.narrow_rows(h)
        mesh = self.mesh_head.out.rows(narrow).view(n, NUM_MESH, 3)
        flag = self.face_flag.rows(narrow).view(n)
        matrices = self.crop_matrices(mesh)
        crops = transform_tensor_bilinear_rows(features, matrices, (FEATURE_SIZE, FEATURE_SIZE), (CROP_SIZE, CROP_SIZE))
        if self.fused:
            return self._fused_regions(n, mesh, flag, matrices, crops)
        return self._regions(n, mesh, flag, matrices, crops)

    def _regions(
        self, n: int, mesh: torch.Tensor, flag: torch.Tensor, matrices: torch.Tensor, crops: torch.Tensor
    ) -> AttentionOutputs:
        """The sub-networks one by one (the reference form of ``_fused_regions``)."""
        c = crops.shape[-1]
        back = matrices * self.point_scale

        def region(k: int) -> torch.Tensor:
            return crops[:, :, k].reshape(-1, c).contiguous()

        lips = self.lips(region(0))
        r_contour, r_iris = self.right_eye(region(1))
        l_contour, l_iris = self.left_eye(region(2))
        return self._outputs(n, mesh, flag, back, [lips, r_contour, r_iris, l_contour, l_iris])

    def _fused_regions(
        self, n: int, mesh: torch.Tensor, flag: torch.Tensor, matrices: torch.Tensor, crops: torch.Tensor
    ) -> AttentionOutputs:
        native = self.native and mesh.device.type == "cpu"
        for m in (self.stream_trunks, self.stream_branches, self.stream_heads):
            m.native = native
        rows = crops.reshape(-1, crops.shape[2] * crops.shape[3])  # (N*256, 3*32): streams side by side
        trunks = self.stream_trunks(rows)
        branches = self.stream_branches(trunks.index_select(1, self.branch_channels))
        points = self.stream_heads(branches)
        return self._outputs(n, mesh, flag, matrices * self.point_scale, points)

    @staticmethod
    def _outputs(
        n: int, mesh: torch.Tensor, flag: torch.Tensor, back: torch.Tensor, points: list[torch.Tensor]
    ) -> AttentionOutputs:
        """Sub-network points (lips, right contour, right iris, left contour, left iris; crop units) mapped back
        into the 192-px input through their crops' matrices."""
        lips, r_contour, r_iris, l_contour, l_iris = points
        return AttentionOutputs(
            mesh,
            transform_landmarks(lips.reshape(n, NUM_LIPS, 2), back[:, 0]),
            transform_landmarks(r_contour.reshape(n, NUM_EYE, 2), back[:, 1]),
            transform_landmarks(l_contour.reshape(n, NUM_EYE, 2), back[:, 2]),
            transform_landmarks(r_iris.reshape(n, NUM_IRIS, 2), back[:, 1]),
            transform_landmarks(l_iris.reshape(n, NUM_IRIS, 2), back[:, 2]),
            flag,
        )

    @staticmethod
    def tflite_names() -> dict[str, str]:
        """torch module path -> name of the TFLite op output whose weights it holds."""
        names = {"stem.conv": "conv2d", "stem_act": "p_re_lu"}
        for i in range(len(_BACKBONE)):
            names[f"backbone.{i}.dw.conv"] = "depthwise_conv2d" if i == 0 else f"depthwise_conv2d_{i}"
            names[f"backbone.{i}.pw"] = f"conv2d_{i + 1}"
            names[f"backbone.{i}.act"] = f"p_re_lu_{i + 1}"

        def head(prefix: str, blocks: int, dw: int, conv: int, prelu: int, out: str) -> None:
            """A _PointHead whose layers are numbered dw.., conv.., prelu.. in graph order."""
            for j in range(blocks):
                names[f"{prefix}.blocks.{j}.dw.conv"] = f"depthwise_conv2d_{dw + j}"
                names[f"{prefix}.blocks.{j}.pw"] = f"conv2d_{conv + j}"
                names[f"{prefix}.blocks.{j}.act"] = f"p_re_lu_{prelu + j}"
            names[f"{prefix}.reduce"] = f"conv2d_{conv + blocks}"
            names[f"{prefix}.reduce_act"] = f"p_re_lu_{prelu + blocks}"
            names[f"{prefix}.narrow.dw.conv"] = f"depthwise_conv2d_{dw + blocks}"
            names[f"{prefix}.narrow.pw"] = f"conv2d_{conv + blocks + 1}"
            names[f"{prefix}.narrow.act"] = f"p_re_lu_{prelu + blocks + 1}"
            names[f"{prefix}.out"] = out

        def trunk(prefix: str, dw: int, conv: int) -> None:
            for j in range(len(_TRUNK)):
                names[f"{prefix}.trunk.{j}.dw.conv"] = f"depthwise_conv2d_{dw + j}"
                names[f"{prefix}.trunk.{j}.pw"] = f"conv2d_{conv + j}"
                names[f"{prefix}.trunk.{j}.act"] = f"p_re_lu_{conv + j}"

        head("mesh_head", 3, 14, 15, 15, "output_mesh")
        names["face_flag"] = "conv_faceflag"
        head("lips", 11, 18, 20, 20, "conv_lips")
        # image-left eye (MediaPipe's "left"): trunk dw30-35 / conv33-38, contour dw36-41 / conv39-45, iris
        # dw42-47 / conv46-52; image-right eye: trunk dw48-53 / conv53-58, contour dw54-59 / conv59-65, iris
        # dw60-65 / conv66-72 (PReLU numbers follow the conv numbers from conv2d_33 on)
        trunk("right_eye", 30, 33)
        head("right_eye.contour", 5, 36, 39, 39, "conv_left_eye")
        head("right_eye.iris", 5, 42, 46, 46, "conv_left_iris")
        trunk("left_eye", 48, 53)
        head("left_eye.contour", 5, 54, 59, 59, "conv_right_eye")
        head("left_eye.iris", 5, 60, 66, 66, "conv_right_iris")
        return names
