"""Per-frame cost of the driver-state stage: features (EFV, MFV, H_F, head pose), the temporal monitor and the
fuzzy estimator, in microseconds per frame (goal: features + estimator under 200 us), and the driver states of
issue 14 (gaze from the iris, road zone, glances, distraction, fatigue, unresponsive, awareness, warnings; goal:
under 100 us)."""

from __future__ import annotations

import time

import numpy as np

from dms.estimator import FuzzyReactionEstimator
from dms.features import compute_frame_features
from dms.gaze import frame_gaze
from dms.state.driver_states import DriverStatesTracker
from dms.state.temporal import DriverMonitor
from models.types import LEFT_EYE_IDX, RIGHT_EYE_IDX, FrameResult

GOAL_US = 200.0
STATES_GOAL_US = 100.0


def _frames(n: int, fps: float = 30.0) -> list[FrameResult]:
    """A synthetic 468-point face that blinks every 3 s, with landmark jitter."""
    rng = np.random.default_rng(1)
    base = rng.normal(0, 40, (468, 3)) + (320.0, 240.0, 0.0)
    base[33], base[263], base[10], base[152] = (270, 220, 0), (370, 220, 0), (320, 150, 0), (320, 330, 0)
    out = []
    for i in range(n):
        lm = base + rng.normal(0, 0.3, base.shape)
        h = 2.0 if (i / fps) % 3.0 < 0.15 else 9.0
        for idx, cx in ((RIGHT_EYE_IDX, 290.0), (LEFT_EYE_IDX, 350.0)):
            pts = [
                (cx - 15, 220),
                (cx - 5, 220 - h),
                (cx + 5, 220 - h),
                (cx + 15, 220),
                (cx + 5, 220 + h),
                (cx - 5, 220 + h),
            ]
            lm[list(idx), :2] = pts
        # iris centres: looking ahead, with a glance to the side (6 px: 30 deg) for 1 s every 7 s
        shift = 6.0 if (i / fps) % 7.0 > 6.0 else 0.0
        iris = np.array([[290.0 + shift, 220.0], [350.0 + shift, 220.0]])
        lm[[33, 133, 362, 263], :2] = [(275, 220), (305, 220), (335, 220), (365, 220)]
        out.append(FrameResult(face_present=True, num_faces=1, landmarks=lm, presence_score=0.99, iris_px=iris))
    return out


def _median_us(samples: list[float]) -> float:
    return float(np.median(samples)) * 1e6


def main() -> int:
    n = 3000
    frames = _frames(n)
    est = FuzzyReactionEstimator.from_toml()
    mon = DriverMonitor()
    t_feat: list[float] = []
    t_mon: list[float] = []
    t_est: list[float] = []
    t_states: list[float] = []
    states = DriverStatesTracker()
    for i, res in enumerate(frames):
        t0 = time.perf_counter()
        f = compute_frame_features(res)
        t1 = time.perf_counter()
        g = frame_gaze(res, f, states.cfg.eye_gaze_gain)  # the gaze: counted with the driver states
        tg = time.perf_counter()
        s = mon.update(i / 30.0, f, i, g)
        t2 = time.perf_counter()
        est.estimate(s, f)
        t3 = time.perf_counter()
        states.observe(s, g, i)
        t4 = time.perf_counter()
        if s.calibrated:  # measure steady state, not the calibration replay
            t_feat.append(t1 - t0)
            t_mon.append(t2 - tg)
            t_est.append(t3 - t2)
            t_states.append(t4 - t3 + tg - t1)
    feat, monitor, estim = _median_us(t_feat), _median_us(t_mon), _median_us(t_est)
    st, st99 = _median_us(t_states), float(np.percentile(t_states, 99)) * 1e6
    total = feat + estim
    print(f"frames measured: {len(t_feat)} (median per frame)")
    print(f"features (EFV, MFV, H_F, head pose): {feat:8.1f} us")
    print(f"temporal monitor:                    {monitor:8.1f} us")
    print(f"fuzzy estimator (16 rules):          {estim:8.1f} us")
    print(
        f"features + estimator:                {total:8.1f} us  (goal < {GOAL_US:.0f} us: "
        f"{'met' if total < GOAL_US else 'NOT met'}, ratio {total / GOAL_US:.2f})"
    )
    print(f"features + monitor + estimator:      {feat + monitor + estim:8.1f} us")
    print(
        f"driver states (gaze .. warnings):     {st:8.1f} us  (p99 {st99:.1f} us; goal < {STATES_GOAL_US:.0f} us: "
        f"{'met' if st < STATES_GOAL_US else 'NOT met'})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
