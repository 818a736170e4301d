"""Fuzzy reaction-time estimator: against simpful (an independent Sugeno implementation), the paper's range,
the unknown cases and rule-base validation."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import simpful  # test-only dev dependency (pyproject [dev])

from dms.errors import DmsError
from dms.estimator import DEFAULT_RULES_PATH, FuzzyReactionEstimator, load_rule_base, parse_rule_base
from dms.features import FrameFeatures
from dms.state.temporal import TemporalState

FEAT = FrameFeatures(0.3, 0.3, 0.3, 0.05, 2.0, 0.0, 0.0, 0.0, 80.0, 1.0)


def state(**kw: float | bool | int) -> TemporalState:
    base = TemporalState(
        timestamp_s=100.0,
        face_present=True,
        features_valid=True,
        calibrated=True,
        calibration_progress=1.0,
        open_eye_level=0.3,
        eye_closure=0.0,
        eye_closed=False,
        eye_closed_s=0.0,
        blink_active=False,
        blink_rate_per_min=15.0,
        perclos=0.02,
        perclos_covered_s=60.0,
        long_closure_active=False,
        long_closures_in_window=0,
        mouth_open=False,
        mouth_open_s=0.0,
        talking=False,
        yawn_active=False,
        yawns_in_window=0,
        looking_away=False,
        looking_away_s=0.0,
        yaw_dev_deg=0.0,
        pitch_dev_deg=0.0,
        mfv_baseline=0.05,
        h_f_baseline=2.0,
    )
    return replace(base, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def est() -> FuzzyReactionEstimator:
    return FuzzyReactionEstimator.from_toml()


def _simpful_system(path: Path) -> tuple[object, list[str]]:
    """The same rule base built in simpful from the TOML text (product AND, Sugeno crisp outputs)."""
    import tomllib

    data = tomllib.loads(path.read_text())
    fs = simpful.FuzzySystem(show_banner=False, verbose=False, operators=["AND_PRODUCT"])
    names = list(data["inputs"])
    for name in names:
        sets = [
            simpful.FuzzySet(function=simpful.Gaussian_MF(mu=t["c"], sigma=t["sigma"]), term=term)
            for term, t in data["inputs"][name]["terms"].items()
        ]
        fs.add_linguistic_variable(name, simpful.LinguisticVariable(sets, concept=name))
    rules = []
    for j, rule in enumerate(data["rules"]):
        fs.set_crisp_output_value(f"y{j}", rule["r_s"])
        cond = " AND ".join(f"({k} IS {v})" for k, v in rule["when"].items())
        rules.append(f"IF {cond} THEN (R IS y{j})")
    fs.add_rules(rules)
    return fs, names


def test_matches_simpful_on_random_inputs(est: FuzzyReactionEstimator) -> None:
    fs, names = _simpful_system(DEFAULT_RULES_PATH)
    assert names == list(est.rules.input_names)
    rng = np.random.default_rng(4)
    for _ in range(150):
        x = {
            "eye_closed_s": float(rng.uniform(0, 1.5)),
            "perclos": float(rng.uniform(0, 0.6)),
            "yawns": float(rng.integers(0, 5)),
            "looking_away_s": float(rng.uniform(0, 3)),
        }
        st = state(
            eye_closed_s=x["eye_closed_s"],
            perclos=x["perclos"],
            yawns_in_window=int(x["yawns"]),
            looking_away_s=x["looking_away_s"],
        )
        e = est.estimate(st, FEAT)
        for k, v in x.items():
            fs.set_variable(k, v)  # type: ignore[attr-defined]
        ref = fs.Sugeno_inference(["R"])["R"]  # type: ignore[attr-defined]
        strengths = fs.get_firing_strengths()  # type: ignore[attr-defined]
        assert e.reaction_time_s == pytest.approx(ref, rel=1e-9, abs=1e-12)
        assert e.rule_strengths == pytest.approx(strengths, rel=1e-9, abs=1e-300)


def test_default_rule_base_shape_and_comments() -> None:
    rb = load_rule_base()
    assert len(rb.outputs) == 16
    assert len({tuple(sorted(r.items())) for r in rb.rule_terms}) == 16  # all combinations, none twice
    text = DEFAULT_RULES_PATH.read_text()
    blocks = text.split("\n[[rules]]\n")[1:]
    assert len(blocks) == 16 and all(re.match(r"# \S", b) for b in blocks)  # a "why" comment per rule
    assert float(rb.outputs.min()) == pytest.approx(0.2) and float(rb.outputs.max()) <= 2.0


def test_paper_range(est: FuzzyReactionEstimator) -> None:
    alert = est.estimate(state(), FEAT)
    assert alert.reaction_time_s is not None and 0.18 <= alert.reaction_time_s <= 0.3
    assert alert.confidence > 0.8 and alert.reason is None
    assert len(alert.rule_strengths) == 16 and max(alert.rule_strengths) == alert.rule_strengths[0]
    for drowsy in (
        state(eye_closed_s=1.0, long_closure_active=True, eye_closed=True),
        state(perclos=0.4),
        state(yawns_in_window=3),
    ):
        r = est.estimate(drowsy, FEAT).reaction_time_s
        assert r is not None and 1.2 <= r <= 2.0
    worst = est.estimate(state(eye_closed_s=1.5, perclos=0.6, yawns_in_window=5, looking_away_s=3.0), FEAT)
    assert worst.reaction_time_s is not None and 1.9 <= worst.reaction_time_s <= 2.0


def test_monotone_in_each_input_between_term_centres(est: FuzzyReactionEstimator) -> None:
    for name, hi in (
        ("eye_closed_s", 1.0),
        ("perclos", 0.4),
        ("yawns_in_window", 3),
        ("looking_away_s", 2.0),
    ):
        grid = np.linspace(0.0, hi, 25)
        values = []
        for v in grid:
            kw = {name: int(round(v)) if name == "yawns_in_window" else float(v)}
            r = est.estimate(state(**kw), FEAT).reaction_time_s
            assert r is not None
            values.append(r)
        assert all(b >= a - 1e-12 for a, b in zip(values, values[1:], strict=False)), name


def test_unknown_cases_never_make_up_a_number(est: FuzzyReactionEstimator) -> None:
    """Each unknown case: R None, confidence 0, a reason code and the detail in words."""
    no_face = est.estimate(state(face_present=False), None)
    assert (no_face.reaction_time_s, no_face.reason, no_face.detail, no_face.confidence) == (
        None, "no_face", "no face", 0.0
    )
    calib = est.estimate(state(calibrated=False, calibration_progress=0.4), FEAT)
    assert (calib.reaction_time_s, calib.reason, calib.detail) == (None, "calibrating", "calibrating (40 %)")
    bad = est.estimate(state(), replace(FEAT, efv=math.nan))
    assert bad.reaction_time_s is None and bad.reason == "invalid_features"
    assert (bad.detail or "").startswith("invalid features")
    nan_in = est.estimate(state(perclos=math.nan), FEAT)
    assert nan_in.reaction_time_s is None and nan_in.reason == "invalid_features" and "perclos" in (nan_in.detail or "")
    assert all(w == 0.0 for w in nan_in.rule_strengths) and len(nan_in.rule_strengths) == 16
    far = est.estimate(state(eye_closed_s=1e6), FEAT)  # every rule underflows to 0
    assert far.reaction_time_s is None and far.reason == "no_rule_fires" and "no rule fires" in (far.detail or "")


def test_unknown_reasons_are_few_codes_whatever_the_progress(est: FuzzyReactionEstimator) -> None:
    """Calibration progress changes the detail on every frame, never the code (one count per cause)."""
    from dms.types import UNKNOWN_REASONS

    calibrating = [est.estimate(state(calibrated=False, calibration_progress=p / 100), FEAT) for p in range(100)]
    assert {e.reason for e in calibrating} == {"calibrating"}
    assert len({e.detail for e in calibrating}) == 100
    cases = [
        est.estimate(state(face_present=False), None),
        calibrating[0],
        est.estimate(state(perclos=math.nan), FEAT),
        est.estimate(state(eye_closed_s=1e6), FEAT),
    ]
    assert {e.reason for e in cases} <= set(UNKNOWN_REASONS) and len({e.reason for e in cases}) == 4


def test_confidence_grows_with_data_and_presence(est: FuzzyReactionEstimator) -> None:
    little = est.estimate(state(perclos_covered_s=1.0), FEAT).confidence
    full = est.estimate(state(perclos_covered_s=60.0), FEAT).confidence
    weak = est.estimate(state(), replace(FEAT, presence_score=0.5)).confidence
    assert 0.0 < little < full <= 1.0
    assert weak == pytest.approx(full * 0.5)


def test_user_rule_base(tmp_path: Path) -> None:
    p = tmp_path / "mine.toml"
    p.write_text(
        "[inputs.efv_rel]\nterms.closed = { c = 0.3, sigma = 0.2 }\nterms.open = { c = 1.0, sigma = 0.2 }\n"
        '[[rules]]\nwhen = { efv_rel = "open" }\nr_s = 0.3\n'
        '[[rules]]\nwhen = { efv_rel = "closed" }\nr_s = 1.5\n'
    )
    e = FuzzyReactionEstimator.from_toml(p)
    r_open = e.estimate(state(), FEAT)
    # efv_rel = 1: w = (exp(-0.49/0.08), 1) -> R = (1.5 w0 + 0.3) / (w0 + 1)
    w0 = math.exp(-(0.7**2) / (2 * 0.04))
    assert r_open.reaction_time_s == pytest.approx((1.5 * w0 + 0.3) / (w0 + 1))
    assert len(r_open.rule_strengths) == 2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[inputs.foo]\nterms.a = { c = 0, sigma = 1 }\n", "unknown input 'foo'"),
        ("[inputs.perclos]\nterms.a = { c = 0, sigma = 0 }\n", "sigma must be > 0"),
        ("[inputs.perclos]\nterms.a = { c = 0, sigma = 1 }\n", "at least one [[rules]]"),
        (
            '[inputs.perclos]\nterms.a = { c = 0, sigma = 1 }\n[[rules]]\nwhen = { perclos = "b" }\nr_s = 1',
            "not one of",
        ),
        (
            '[inputs.perclos]\nterms.a = { c = 0, sigma = 1 }\n[[rules]]\nwhen = { perclos = "a" }\n',
            "exactly `when`",
        ),
        (
            '[inputs.perclos]\nterms.a = { c = 0, sigma = 1 }\n[[rules]]\nwhen = { yawns = "a" }\nr_s = 1\n',
            "no [inputs.yawns]",
        ),
        ('[inputs.perclos]\nterms.a = { c = "x", sigma = 1 }\n', "finite number"),
        ("rules = [", "invalid TOML"),
    ],
)
def test_rule_base_validation_one_line_errors(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(DmsError) as info:
        load_rule_base(p)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_missing_rule_file() -> None:
    with pytest.raises(DmsError, match="not found"):
        FuzzyReactionEstimator.from_toml("/nonexistent/rules.toml")
    with pytest.raises(DmsError):
        parse_rule_base({})


# ---------------------------------------------------------------- temporal stage -> estimator


def _drive(
    signal: Callable[[float], FrameFeatures], duration_s: float, fps: float = 30.0
) -> list[float | None]:
    from dms.state.temporal import DriverMonitor

    mon = DriverMonitor()
    est = FuzzyReactionEstimator.from_toml()
    out: list[float | None] = []
    for i in range(int(duration_s * fps)):
        f = signal(i / fps)
        out.append(est.estimate(mon.update(i / fps, f), f).reaction_time_s)
    return out


def test_end_to_end_alert_long_closure_and_yawns() -> None:
    fps = 30.0

    def alert(t: float) -> FrameFeatures:  # a 0.15 s blink every 4 s
        return replace(FEAT, efv=0.1 if (t % 4.0) < 0.15 else 0.3)

    r = _drive(alert, 120.0)
    assert all(v is None for v in r[:55]) and all(v is not None for v in r[61:])  # unknown while calibrating
    tail = np.array(r[int(60 * fps) :], dtype=float)
    assert 0.18 <= float(np.median(tail)) <= 0.3 and float(tail.max()) < 0.45

    def microsleep(t: float) -> FrameFeatures:  # alert, then a 1.5 s closure at t = 60 s
        return replace(FEAT, efv=0.1 if 60.0 <= t < 61.5 or (t % 4.0) < 0.15 else 0.3)

    r = _drive(microsleep, 62.0)
    assert (r[int(61.4 * fps)] or 0.0) >= 1.2

    def yawner(t: float) -> FrameFeatures:  # a 2 s yawn every 40 s from t = 10 s
        return replace(FEAT, mfv=0.8 if t >= 10 and ((t - 10) % 40.0) < 2.0 else 0.05)

    r = _drive(yawner, 135.0)
    assert (r[-1] or 0.0) >= 1.2  # four yawns within 5 min
    assert (r[int(9 * fps)] or 0.0) < 0.3  # before the first yawn
