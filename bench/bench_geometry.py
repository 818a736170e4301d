"""Cost of the head-pose fit (dms/face_geometry.py, MediaPipe's face geometry in numpy) per face, on one core
(goal: under 100 us per face per frame), interleaved with the four-point estimate it replaced
(dms.features.head_pose_deg) and with the fit batched over 16 faces (the batched face stage). Synthetic 478-point
faces (the canonical model at random poses, 1 px noise, 1280x720). ``taskset -c 1 python -m bench geometry``; medians
of interleaved rounds, with the best round and the load average (on a shared machine read the ratio to the old
estimate)."""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from dms.face_geometry import face_geometry, project_face, rotation_from_angles
from dms.features import head_pose_deg

GOAL_US = 100.0
W, H = 1280, 720


def _faces(n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    out = []
    for _ in range(n):
        rot = rotation_from_angles(rng.uniform(-45, 45), rng.uniform(-20, 20), rng.uniform(-10, 10))
        lm = project_face(rot, (rng.uniform(-10, 10), rng.uniform(-5, 5), -rng.uniform(45, 90)), (W, H))
        lm = np.vstack([lm, lm[:10]])  # 478 rows, as the attention mesh gives
        out.append(lm + rng.normal(0.0, 1.0, lm.shape))
    return np.asarray(out)


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    faces = _faces(256)
    rounds = 8
    one: list[float] = []
    old: list[float] = []
    batched: list[float] = []
    for _ in range(rounds):  # interleaved: each round times all three on the same faces
        t0 = time.perf_counter()
        for lm in faces:
            face_geometry(lm, (W, H))
        t1 = time.perf_counter()
        for lm in faces:
            head_pose_deg(lm)
        t2 = time.perf_counter()
        for k in range(0, len(faces), 16):
            face_geometry(faces[k : k + 16], (W, H))
        t3 = time.perf_counter()
        one.append((t1 - t0) / len(faces))
        old.append((t2 - t1) / len(faces))
        batched.append((t3 - t2) / len(faces))
    g, o, b = (float(np.median(x)) * 1e6 for x in (one, old, batched))
    g_best, o_best, b_best = (min(x) * 1e6 for x in (one, old, batched))
    print(f"cpu: {_cpu_name()}, load average {os.getloadavg()[0]:.2f} (read the ratio to the old estimate under load)")
    print(f"faces: {len(faces)} x {rounds} rounds, interleaved (median of the rounds, us per face)")
    print(
        f"face geometry, one face per call:  {g:8.1f} us  (goal < {GOAL_US:.0f} us: "
        f"{'met' if g < GOAL_US else 'NOT met'}, ratio {g / GOAL_US:.2f})"
    )
    print(f"face geometry, 16 faces per call:  {b:8.1f} us")
    print(f"four-point estimate (old):         {o:8.1f} us  (geometry / old = {g / o:.2f}x)")
    print(f"best round (least disturbed by other load): {g_best:.1f} / {b_best:.1f} / {o_best:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
