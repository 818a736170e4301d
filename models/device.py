"""Run-time choice of the torch device and CPU thread count."""

from __future__ import annotations

import torch

from models.errors import ModelError

DEVICE_CHOICES: tuple[str, ...] = ("auto", "cpu", "cuda")


def select_device(spec: str = "auto") -> torch.device:
    """Return the torch device for ``spec``: "auto" (CUDA if available, else CPU), "cpu", "cuda" or "cuda:N".

    Raises ModelError (one line) when CUDA is requested but not available, or the spec is unknown.
    """
    text = str(spec).strip().lower()
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if text == "cpu":
        return torch.device("cpu")
    if text == "cuda" or text.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise ModelError(f"device {spec!r} requested but CUDA is not available (torch {torch.__version__})")
        device = torch.device(text)
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ModelError(f"device {spec!r} requested but only {torch.cuda.device_count()} CUDA device(s) exist")
        return device
    raise ModelError(f"unknown device {spec!r}; use {', '.join(DEVICE_CHOICES)} or cuda:N")


def configure_threads(num_threads: int | None) -> None:
    """Set torch's intra-op CPU threads when ``num_threads`` is a positive int; None or 0 leaves the default.

    This is process-wide (torch has one intra-op pool), so call it once at start-up.
    """
    if num_threads is None or num_threads == 0:
        return
    if num_threads < 0:
        raise ModelError(f"torch threads must be >= 0 (0 = default), got {num_threads}")
    if torch.get_num_threads() != num_threads:
        torch.set_num_threads(int(num_threads))
