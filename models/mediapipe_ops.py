"""MediaPipe's three custom TFLite operators of the attention face mesh, written in torch from their definitions
(google-ai-edge/mediapipe, mediapipe/util/tflite/operations/, version 2 of each; Apache-2.0). Batched: every
function takes a leading batch dimension N.

- ``landmarks_to_transform_matrix`` (Landmarks2TransformMatrix v2): a rotated crop around a subset of the
  landmarks. rotation r = target - atan2(y_right - y_left, x_right - x_left) from two landmarks; the subset is
  rotated by r, its axis-aligned bounds give the crop size (w, h) and centre (rotated back by -r). The 4x4
  matrix maps crop pixel (u, v) of an out_w x out_h crop to the landmarks' frame:
  ``p = c + R(-r) diag(scale_x w / out_w, scale_y h / out_h) ((u, v) - (out_w / 2, out_h / 2))``; rows 3-4 and
  column 3 (z) are the identity.
- ``transform_tensor_bilinear`` (TransformTensorBilinear v2): samples an NHWC feature map through that matrix
  with pixel-centre alignment, t = M (u + 1/2, v + 1/2) - 1/2, bilinear between the four integer neighbours
  (floor) with zeros for neighbours outside the map, and zero wherever t lies outside [0, W-1] x [0, H-1].
- ``transform_landmarks`` (TransformLandmarks v2): 2-D points mapped by the first two rows of the matrix
  (x' = m00 x + m01 y + m03, z = 0), no pixel-centre correction.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def landmarks_to_transform_matrix(
    landmarks: torch.Tensor,
    subset: torch.Tensor,
    left_idx: int,
    right_idx: int,
    out_hw: tuple[int, int],
    scale_xy: tuple[float, float],
    target_rotation_rad: float = 0.0,
) -> torch.Tensor:
    """(N, K, >=2) landmarks, (S,) int64 subset indices -> (N, 4, 4) crop-to-landmark matrices."""
    left = torch.tensor([left_idx], device=landmarks.device)
    right = torch.tensor([right_idx], device=landmarks.device)
    return landmarks_to_transform_matrices(landmarks, subset[None], left, right, out_hw, scale_xy, target_rotation_rad)[
        :, 0
    ]


def landmarks_to_transform_matrices(
    landmarks: torch.Tensor,
    subsets: torch.Tensor,
    left_idx: torch.Tensor,
    right_idx: torch.Tensor,
    out_hw: tuple[int, int],
    scale_xy: tuple[float, float],
    target_rotation_rad: float = 0.0,
) -> torch.Tensor:
    """R crops at once: (N, K, >=2) landmarks, (R, S) subsets (shorter subsets padded by repeating one of their
    indices: bounds do not change), (R,) rotation landmark indices -> (N, R, 4, 4)."""
    xy = landmarks[..., :2]
    n, regions = xy.shape[0], subsets.shape[0]
    d = xy[:, right_idx] - xy[:, left_idx]  # (N, R, 2)
    r = target_rotation_rad - torch.atan2(d[..., 1], d[..., 0])
    cos, sin = torch.cos(r)[..., None], torch.sin(r)[..., None]
    pts = xy[:, subsets.reshape(-1)].view(n, regions, -1, 2)
    # rotate by r: (x cos - y sin, x sin + y cos)
    rx = pts[..., 0] * cos - pts[..., 1] * sin
    ry = pts[..., 0] * sin + pts[..., 1] * cos
    xmin, xmax = rx.amin(-1), rx.amax(-1)
    ymin, ymax = ry.amin(-1), ry.amax(-1)
    mx, my = (xmin + xmax) / 2, (ymin + ymax) / 2
    cos, sin = cos[..., 0], sin[..., 0]
    # centre rotated back by -r: (x cos + y sin, -x sin + y cos)
    cx = mx * cos + my * sin
    cy = -mx * sin + my * cos
    out_h, out_w = out_hw
    sx = scale_xy[0] * (xmax - xmin) / out_w
    sy = scale_xy[1] * (ymax - ymin) / out_h
    # A = R(-r) diag(sx, sy); R(-r) = [[cos, sin], [-sin, cos]]
    a00, a01 = cos * sx, sin * sy
    a10, a11 = -sin * sx, cos * sy
    tx = cx - a00 * (out_w / 2) - a01 * (out_h / 2)
    ty = cy - a10 * (out_w / 2) - a11 * (out_h / 2)
    zero, one = torch.zeros_like(tx), torch.ones_like(tx)
    rows = [a00, a01, zero, tx, a10, a11, zero, ty, zero, zero, one, zero, zero, zero, zero, one]
    return torch.stack(rows, -1).view(n, regions, 4, 4)


_CORNER_DX = (0, 1, 0, 1)  # the four neighbours: (y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)
_CORNER_DY = (0, 0, 1, 1)


def bilinear_taps(
    matrix: torch.Tensor, in_hw: tuple[int, int], out_hw: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The sampling of ``transform_tensor_bilinear`` as taps: (N, P, 4) int64 indices into the H*W positions of
    one sample (H*W = the zero position for taps outside the map) and (N, P, 4) float weights, P = out_h*out_w
    in row-major order."""
    in_h, in_w = in_hw
    out_h, out_w = out_hw
    dev, dt = matrix.device, matrix.dtype
    v, u = torch.meshgrid(
        torch.arange(out_h, device=dev, dtype=dt) + 0.5, torch.arange(out_w, device=dev, dtype=dt) + 0.5, indexing="ij"
    )
    uv1 = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)  # (3, P)
    # t = M (u + 1/2, v + 1/2) - 1/2, x and y together: (N, 2, 3) @ (3, P)
    t = torch.matmul(matrix[:, :2][:, :, [0, 1, 3]], uv1) - 0.5
    tx, ty = t[:, 0], t[:, 1]
    inside = (tx >= 0) & (tx <= in_w - 1) & (ty >= 0) & (ty <= in_h - 1)
    x0, y0 = torch.floor(tx), torch.floor(ty)
    fx, fy = (tx - x0)[..., None], (ty - y0)[..., None]
    dx = torch.tensor(_CORNER_DX, device=dev, dtype=dt)
    dy = torch.tensor(_CORNER_DY, device=dev, dtype=dt)
    xi, yi = x0[..., None] + dx, y0[..., None] + dy  # (N, P, 4)
    w = (dx * fx + (1 - dx) * (1 - fx)) * (dy * fy + (1 - dy) * (1 - fy))
    valid = inside[..., None] & (xi >= 0) & (xi < in_w) & (yi >= 0) & (yi < in_h)
    idx = torch.where(valid, yi * in_w + xi, torch.full_like(xi, in_h * in_w)).long()
    return idx, w * valid


def transform_tensor_bilinear_taps(
    rows: torch.Tensor, matrices: torch.Tensor, in_hw: tuple[int, int], out_hw: tuple[int, int]
) -> torch.Tensor:
    """``transform_tensor_bilinear`` on NHWC rows in the explicit form of the definition (four gathered
    neighbours per output pixel, ``bilinear_taps``): (N*H*W, C) rows and (N, R, 4, 4) matrices (R crops of each
    sample) -> (N, out_h*out_w, R, C). The reference of the faster ``transform_tensor_bilinear_rows``."""
    n, regions = matrices.shape[:2]
    hw = in_hw[0] * in_hw[1]
    c = rows.shape[1]
    idx, w = bilinear_taps(matrices.reshape(n * regions, 4, 4), in_hw, out_hw)
    idx = idx.view(n, regions, -1, 4).transpose(1, 2)  # (N, P, R, 4)
    w = w.view(n, regions, -1, 4).transpose(1, 2)
    padded = torch.cat([rows.view(n, hw, c), rows.new_zeros(n, 1, c)], dim=1).view(-1, c)  # zero row per sample
    base = (torch.arange(n, device=rows.device) * (hw + 1)).view(-1, 1, 1, 1)
    taps = padded.index_select(0, (idx + base).reshape(-1)).view(n, -1, regions, 4, c)
    return (taps * w.unsqueeze(-1)).sum(3)


def transform_tensor_bilinear_rows(
    rows: torch.Tensor, matrices: torch.Tensor, in_hw: tuple[int, int], out_hw: tuple[int, int]
) -> torch.Tensor:
    """``transform_tensor_bilinear`` on NHWC rows: (N*H*W, C) rows and (N, R, 4, 4) matrices (R crops of each
    sample) -> (N, out_h*out_w, R, C), the R crops side by side per output position.

    One ``grid_sample`` (bilinear, zero padding, ``align_corners=True`` so -1 and 1 are the centres of pixels 0 and
    W-1, i.e. pixel-index coordinates as in the definition) and the definition's zero outside [0, W-1] x [0, H-1]
    as a mask; equal to ``transform_tensor_bilinear_taps`` up to float rounding (tested)."""
    n, regions = matrices.shape[:2]
    in_h, in_w = in_hw
    out_h, out_w = out_hw
    c = rows.shape[1]
    dev, dt = rows.device, rows.dtype
    v, u = torch.meshgrid(
        torch.arange(out_h, device=dev, dtype=dt) + 0.5, torch.arange(out_w, device=dev, dtype=dt) + 0.5, indexing="ij"
    )
    uv1 = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)  # (3, P)
    t = torch.matmul(matrices[:, :, :2][..., [0, 1, 3]].to(dt), uv1) - 0.5  # (N, R, 2, P) pixel-index coordinates
    size = torch.tensor([in_w - 1, in_h - 1], device=dev, dtype=dt).view(1, 1, 2, 1)
    inside = ((t >= 0) & (t <= size)).all(2)  # (N, R, P)
    grid = (t * (2.0 / size) - 1).transpose(2, 3).reshape(n, regions * out_h, out_w, 2)
    image = rows.view(n, in_h, in_w, c).permute(0, 3, 1, 2)
    out = F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=True)  # (N, C, R*oh, ow)
    out = out.view(n, c, regions, out_h * out_w) * inside.view(n, 1, regions, -1)
    return out.permute(0, 3, 2, 1).contiguous()


def transform_tensor_bilinear(features: torch.Tensor, matrix: torch.Tensor, out_hw: tuple[int, int]) -> torch.Tensor:
    """(N, H, W, C) NHWC features, (N, 4, 4) matrices -> (N, out_h, out_w, C) (TransformTensorBilinear v2)."""
    n, h, w, c = features.shape
    rows = features.reshape(-1, c)
    out = transform_tensor_bilinear_rows(rows, matrix.view(n, 1, 4, 4), (h, w), out_hw)
    return out.reshape(n, out_hw[0], out_hw[1], c)


def transform_landmarks(points: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """(N, K, 2) points, (N, 4, 4) matrices -> (N, K, 2) (TransformLandmarks v2, two dimensions)."""
    a = matrix[:, :2, :2]
    t = matrix[:, :2, 3]
    return torch.baddbmm(t.unsqueeze(1), points, a.transpose(1, 2))
