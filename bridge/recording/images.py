"""Frame preparation for logging: privacy blur and JPEG encoding (pure functions, BGR uint8 in)."""

from __future__ import annotations

import cv2
import numpy as np

BLUR_MARGIN = 0.25  # the blurred region extends the face box by this fraction of its size on every side
BLUR_CELLS = 12  # the face region is reduced to about this many cells across before it is scaled back


def _pixelate(region: np.ndarray, cells: int) -> np.ndarray:
    h, w = region.shape[:2]
    scale = max(w, h) / cells
    small_w, small_h = max(1, round(w / scale)), max(1, round(h / scale))
    small = cv2.resize(region, (small_w, small_h), interpolation=cv2.INTER_AREA)
    coarse = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    k = max(3, (min(w, h) // cells) | 1)
    return cv2.GaussianBlur(coarse, (k, k), 0)


def blur_face(frame_bgr: np.ndarray, box_xyxy: np.ndarray | None) -> np.ndarray:
    """A copy of the frame with the face region (box + margin) made unrecognisable.

    Without a face box the whole frame is blurred: a face the detector missed may still be there.
    """
    out = np.array(frame_bgr, copy=True)
    h, w = out.shape[:2]
    if box_xyxy is None or not np.all(np.isfinite(box_xyxy)):
        out[...] = _pixelate(out, 3 * BLUR_CELLS)
        return out
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    mx, my = BLUR_MARGIN * (x1 - x0), BLUR_MARGIN * (y1 - y0)
    xa, ya = max(0, int(np.floor(x0 - mx))), max(0, int(np.floor(y0 - my)))
    xb, yb = min(w, int(np.ceil(x1 + mx))), min(h, int(np.ceil(y1 + my)))
    if xb - xa < 2 or yb - ya < 2:
        out[...] = _pixelate(out, 3 * BLUR_CELLS)
        return out
    out[ya:yb, xa:xb] = _pixelate(out[ya:yb, xa:xb], BLUR_CELLS)
    return out


def encode_jpeg(frame_bgr: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of a BGR (or grey) uint8 frame."""
    ok, buf = cv2.imencode(".jpg", frame_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return bytes(buf.tobytes())
