"""Lockstep: several videos tracked side by side, their network calls batched across the videos.

In the default ``tracking`` face mode a frame's landmark ROI comes from the previous frame's landmarks, so the
frames of one video cannot go through the networks together. Frames of *different* videos can: each video runs
its own unchanged ``FaceStage`` (and the whole pipeline) in its own thread, and every network call goes through
a :class:`Lockstep` that waits until each video still running is waiting on a call, then runs all waiting
calls of one network as one batch (the attention mesh on every video's crop, the detector on every video that
needs it) and hands each video its own outputs. A sample's outputs do not depend on the batch on the CPU
(models/batch.py), so each video gets exactly the results of running alone (tests/test_lockstep.py).

The threads share one core: the Python parts (decoding, crops, features, writing) run one after the other
under the GIL and only the network calls are merged. Per-frame timings (``face_ms``) include the wait for the
other videos.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from models.attention import AttentionBackend
from models.pipeline import BatchInferenceBackend

MESH = "mesh"
DETECTOR = "detector"


@dataclass
class _Call:
    network: str
    x: np.ndarray  # (1, H, W, 3)
    outputs: tuple[np.ndarray, ...] | None = None
    error: BaseException | None = None
    done: bool = False


class Lockstep:
    """Merges the network calls of ``participants`` threads (one per video) into batches.

    ``networks[name]`` runs a (N, H, W, 3) batch and returns arrays with the batch first. Each participant calls
    :meth:`call` for its network steps and :meth:`leave` once at its end (also after an error); a batch runs
    when every participant that has not left is waiting in :meth:`call`."""

    def __init__(self, participants: int, networks: dict[str, Callable[[np.ndarray], tuple[np.ndarray, ...]]]):
        if participants < 1:
            raise ValueError(f"lockstep needs at least one participant, got {participants}")
        self.networks = dict(networks)
        self._live = participants
        self._waiting: list[_Call] = []
        self._cond = threading.Condition()
        self.batches: dict[str, list[int]] = {name: [] for name in networks}  # batch sizes run, per network

    def call(self, network: str, x: np.ndarray) -> tuple[np.ndarray, ...]:
        """``networks[network]`` on ``x`` (one sample), run in a batch with the other participants' calls."""
        if network not in self.networks:
            raise KeyError(f"unknown network {network!r}")
        if x.ndim != 4 or x.shape[0] != 1:
            raise ValueError(f"lockstep calls take one sample (1, H, W, C), got shape {x.shape}")
        item = _Call(network, x)
        with self._cond:
            if self._live <= 0:
                raise RuntimeError("lockstep: call after every participant left")
            self._waiting.append(item)
            self._run_if_all_waiting()
            while not item.done:
                self._cond.wait()
        if item.error is not None:
            raise item.error
        assert item.outputs is not None
        return item.outputs

    def leave(self) -> None:
        """This participant makes no more calls (its video ended or failed)."""
        with self._cond:
            self._live -= 1
            self._run_if_all_waiting()

    def _run_if_all_waiting(self) -> None:
        """Run every waiting call, one batch per network, when each live participant waits (lock held)."""
        if not self._waiting or len(self._waiting) < self._live:
            return
        calls, self._waiting = self._waiting, []
        for name, run in self.networks.items():
            group = [c for c in calls if c.network == name]
            if not group:
                continue
            self.batches[name].append(len(group))
            try:
                outputs = run(np.concatenate([c.x for c in group]))
                for i, c in enumerate(group):
                    c.outputs = tuple(o[i : i + 1] for o in outputs)
            except BaseException as exc:  # every caller of this batch gets the error
                for c in group:
                    c.error = exc
            for c in group:
                c.done = True
        self._cond.notify_all()


class LockstepBackend:
    """The face networks of one participant: ``detector`` (and FaceMesh's ``mesh``) through the lockstep, in
    the ``InferenceBackend`` shape that ``FaceStage`` takes."""

    def __init__(self, lockstep: Lockstep, backend: BatchInferenceBackend) -> None:
        self.lockstep = lockstep
        self.backend = backend
        self.device = getattr(backend, "device", None)

    def detector(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        reg, logits = self.lockstep.call(DETECTOR, x)
        return reg[0], logits[0]

    def mesh(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        return self.backend.mesh(x)  # FaceMesh is not run in lockstep (only the attention mesh is)


class LockstepAttention:
    """The attention mesh of one participant through the lockstep (``AttentionBackend``)."""

    def __init__(self, lockstep: Lockstep) -> None:
        self.lockstep = lockstep

    def attention_mesh(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        landmarks, logits = self.lockstep.call(MESH, x)
        return landmarks, logits


def lockstep_networks(
    backend: BatchInferenceBackend, attention: AttentionBackend
) -> dict[str, Callable[[np.ndarray], tuple[np.ndarray, ...]]]:
    """The two networks of the default face stage as lockstep batch runners."""

    def detector(x: np.ndarray) -> tuple[np.ndarray, ...]:
        return backend.detector_batch(x)

    def mesh(x: np.ndarray) -> tuple[np.ndarray, ...]:
        return attention.attention_mesh(x)

    return {DETECTOR: detector, MESH: mesh}
