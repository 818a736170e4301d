"""Fuzzy reaction-time estimator: a zero-order Sugeno system with Gaussian membership functions.

``w_j = prod_k exp(-(x_k - c_jk)^2 / (2 sigma_jk^2))`` over rule j's antecedents, and the reaction time
is the weighted average ``R = sum_j w_j y_j / sum_j w_j`` of the rules' constant outputs ``y_j`` (s), as
in the paper. The rule base and membership parameters come from a TOML file (``dms/fuzzy_rules.toml`` by
default), validated on load. R is never made up: with no face, an uncalibrated driver or invalid inputs
it is None with a reason.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dms.errors import DmsError
from dms.features import FrameFeatures
from dms.state.temporal import TemporalState
from dms.types import UnknownReason

DEFAULT_RULES_PATH = Path(__file__).resolve().parent / "fuzzy_rules.toml"

InputFn = Callable[[TemporalState, FrameFeatures], float]

# The inputs a rule base may use (see fuzzy_rules.toml for their meaning and units).
INPUTS: dict[str, InputFn] = {
    "eye_closed_s": lambda s, f: s.eye_closed_s,
    "perclos": lambda s, f: s.perclos,
    "yawns": lambda s, f: float(s.yawns_in_window),
    "looking_away_s": lambda s, f: s.looking_away_s,
    "long_closures": lambda s, f: float(s.long_closures_in_window),
    "blink_rate_per_min": lambda s, f: s.blink_rate_per_min,
    "efv_rel": lambda s, f: f.efv / s.open_eye_level if s.open_eye_level > 0 else math.nan,
    "mfv": lambda s, f: f.mfv,
    "h_f_dev": lambda s, f: abs(f.h_f - s.h_f_baseline),
}

# Valid time in the PERCLOS window after which the data part of the confidence is full, s.
CONFIDENCE_FULL_S = 10.0


@dataclass(frozen=True)
class ReactionEstimate:
    """One estimate. ``reaction_time_s`` None = unknown: ``reason`` says why (a code of
    :data:`dms.types.UNKNOWN_REASONS`), ``detail`` in words, and ``confidence`` is 0."""

    reaction_time_s: float | None
    confidence: float  # 0..1
    reason: UnknownReason | None
    rule_strengths: tuple[float, ...]  # firing strength of each rule (rule-base order), 0..1
    inputs: Mapping[str, float] = field(default_factory=dict)  # the crisp inputs used
    detail: str | None = None  # the reason in words, e.g. "calibrating (40 %)"


@dataclass(frozen=True)
class RuleBase:
    """Validated rule base: inputs in a fixed order, per-rule centres and 1/(2 sigma^2) (0 = don't care)."""

    input_names: tuple[str, ...]
    terms: Mapping[str, Mapping[str, tuple[float, float]]]  # input -> term -> (c, sigma)
    centres: np.ndarray  # (rules, inputs)
    inv_two_sigma2: np.ndarray  # (rules, inputs): 1 / (2 sigma^2), 0 where the rule does not use the input
    outputs: np.ndarray  # (rules,) s
    rule_terms: tuple[Mapping[str, str], ...]  # each rule's antecedents (input -> term)
    source: str


def _num(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise DmsError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def parse_rule_base(data: Mapping[str, Any], source: str = "<rules>") -> RuleBase:
    """Validate a parsed TOML rule base; every problem is one DmsError line naming the place."""
    inputs = data.get("inputs")
    if not isinstance(inputs, Mapping) or not inputs:
        raise DmsError(f"{source}: needs an [inputs.NAME] table with at least one input")
    terms: dict[str, dict[str, tuple[float, float]]] = {}
    for name, table in inputs.items():
        if name not in INPUTS:
            raise DmsError(f"{source}: unknown input {name!r} (known: {', '.join(sorted(INPUTS))})")
        tt = table.get("terms") if isinstance(table, Mapping) else None
        if not isinstance(tt, Mapping) or not tt:
            raise DmsError(f"{source}: input {name!r} needs terms (terms.TERM = {{ c = ..., sigma = ... }})")
        terms[name] = {}
        for term, mf in tt.items():
            where = f"{source}: inputs.{name}.terms.{term}"
            if not isinstance(mf, Mapping) or set(mf) != {"c", "sigma"}:
                raise DmsError(f"{where} must be {{ c = NUMBER, sigma = NUMBER }}")
            c = _num(mf["c"], f"{where}.c")
            sigma = _num(mf["sigma"], f"{where}.sigma")
            if sigma <= 0.0:
                raise DmsError(f"{where}.sigma must be > 0, got {sigma}")
            terms[name][term] = (c, sigma)
    rules = data.get("rules")
    if not isinstance(rules, list) or not rules:
        raise DmsError(f"{source}: needs at least one [[rules]] entry")
    names = tuple(terms)
    n_r, n_i = len(rules), len(names)
    centres = np.zeros((n_r, n_i))
    inv = np.zeros((n_r, n_i))
    outputs = np.zeros(n_r)
    rule_terms: list[Mapping[str, str]] = []
    for j, rule in enumerate(rules):
        where = f"{source}: rules[{j}]"
        if not isinstance(rule, Mapping) or set(rule) != {"when", "r_s"}:
            raise DmsError(f"{where} must have exactly `when` (a table) and `r_s` (seconds)")
        when = rule["when"]
        if not isinstance(when, Mapping) or not when:
            raise DmsError(f"{where}.when must name at least one input = term")
        for name, term in when.items():
            if name not in terms:
                raise DmsError(f"{where}.when uses input {name!r} that has no [inputs.{name}] table")
            if not isinstance(term, str) or term not in terms[name]:
                raise DmsError(f"{where}.when: {name} = {term!r} is not one of {sorted(terms[name])}")
            c, sigma = terms[name][term]
            k = names.index(name)
            centres[j, k] = c
            inv[j, k] = 1.0 / (2.0 * sigma * sigma)
        outputs[j] = _num(rule["r_s"], f"{where}.r_s")
        if outputs[j] < 0.0:
            raise DmsError(f"{where}.r_s must be >= 0 s, got {outputs[j]}")
        rule_terms.append(dict(when))
    return RuleBase(names, terms, centres, inv, outputs, tuple(rule_terms), source)


def load_rule_base(path: str | Path | None = None) -> RuleBase:
    p = Path(path) if path is not None else DEFAULT_RULES_PATH
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise DmsError(f"rule base not found: {p}") from None
    except OSError as exc:
        raise DmsError(f"cannot read rule base {p}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise DmsError(f"{p}: invalid TOML: {exc}") from None
    return parse_rule_base(data, str(p))


def firing_strengths(rb: RuleBase, x: np.ndarray) -> np.ndarray:
    """w_j = prod_k exp(-(x_k - c_jk)^2 / (2 sigma_jk^2)) (product t-norm); x in rb.input_names order."""
    d = x[None, :] - rb.centres
    w: np.ndarray = np.exp(-(d * d * rb.inv_two_sigma2).sum(axis=1))
    return w


def sugeno(rb: RuleBase, x: np.ndarray) -> tuple[float, np.ndarray]:
    """(R, w): weighted-average output; R is NaN when no rule fires at all."""
    w = firing_strengths(rb, x)
    total = float(w.sum())
    if not total > 0.0:
        return math.nan, w
    return float(w @ rb.outputs) / total, w


class FuzzyReactionEstimator:
    """Reaction time R (s) from the temporal state and the frame's features."""

    def __init__(self, rule_base: RuleBase) -> None:
        self.rules = rule_base
        self._fns = [INPUTS[n] for n in rule_base.input_names]
        self._zeros = tuple(0.0 for _ in range(len(rule_base.outputs)))

    @classmethod
    def from_toml(cls, path: str | Path | None = None) -> FuzzyReactionEstimator:
        """Load a rule base (the packaged default when ``path`` is None)."""
        return cls(load_rule_base(path))

    def _unknown(
        self, reason: UnknownReason, detail: str, inputs: Mapping[str, float] | None = None
    ) -> ReactionEstimate:
        return ReactionEstimate(None, 0.0, reason, self._zeros, dict(inputs or {}), detail)

    def estimate(self, state: TemporalState, features: FrameFeatures | None) -> ReactionEstimate:
        if features is None or not state.face_present:
            return self._unknown("no_face", "no face")
        if not state.calibrated:
            return self._unknown("calibrating", f"calibrating ({100.0 * state.calibration_progress:.0f} %)")
        if not features.valid or not state.features_valid:
            return self._unknown("invalid_features", "invalid features (non-finite EFV, MFV, H_F or head pose)")
        values = [fn(state, features) for fn in self._fns]
        inputs = dict(zip(self.rules.input_names, values, strict=True))
        bad = [n for n, v in inputs.items() if not math.isfinite(v)]
        if bad:
            return self._unknown("invalid_features", f"invalid features: {', '.join(bad)} not finite", inputs)
        r, w = sugeno(self.rules, np.asarray(values, dtype=np.float64))
        if not math.isfinite(r):
            return self._unknown("no_rule_fires", "inputs outside the rule base (no rule fires)", inputs)
        data = 0.5 + 0.5 * min(1.0, state.perclos_covered_s / CONFIDENCE_FULL_S)
        presence = 1.0 if features.presence_score is None else min(1.0, max(0.0, features.presence_score))
        confidence = float(min(1.0, float(w.max())) * data * presence)
        return ReactionEstimate(r, confidence, None, tuple(float(v) for v in w), inputs)
