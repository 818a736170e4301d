"""Load the converted weights (safetensors, torch only) into the torch modules, checked by the manifest."""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import torch
from torch import nn

from models.attention_mesh import AttentionMesh
from models.blazeface import BlazeFace
from models.errors import ModelError
from models.facemesh import FaceMesh
from models.irisnet import IrisLandmarkNet

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
MODEL_KEYS: tuple[str, ...] = ("blazeface_short", "facemesh", "iris_landmark", "attention_mesh")

log = logging.getLogger("hmvfas.models")


def build_model(key: str) -> nn.Module:
    """An untrained module for ``key`` ("blazeface_short", "facemesh", "iris_landmark" or "attention_mesh")."""
    if key == "blazeface_short":
        return BlazeFace()
    if key == "facemesh":
        return FaceMesh()
    if key == "iris_landmark":
        return IrisLandmarkNet()
    if key == "attention_mesh":
        return AttentionMesh()
    raise ModelError(f"unknown model {key!r}; known: {', '.join(MODEL_KEYS)}")


def read_manifest(weights_dir: Path = WEIGHTS_DIR) -> dict[str, dict[str, object]]:
    path = Path(weights_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
        models = manifest["models"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelError(f"cannot read weight manifest {path}: {exc}; run python -m models.convert") from exc
    if not isinstance(models, dict):
        raise ModelError(f"weight manifest {path} has no 'models' table")
    return models


def load_model(key: str, device: torch.device | str = "cpu", weights_dir: Path = WEIGHTS_DIR) -> nn.Module:
    """The model with its converted weights, in eval mode, channels_last, on ``device``.

    The safetensors file's SHA-256 must match the manifest (ModelError otherwise)."""
    # lazy: loads safetensors (heavy, optional)
    from safetensors.torch import load

    entry = read_manifest(weights_dir).get(key)
    if not isinstance(entry, dict):
        raise ModelError(f"model {key!r} missing from {Path(weights_dir) / 'manifest.json'}")
    path = Path(weights_dir) / str(entry["file"])
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise ModelError(f"cannot read weights {path}: {exc.strerror}") from exc
    digest = hashlib.sha256(blob).hexdigest()
    if digest != entry.get("sha256"):
        raise ModelError(
            f"weights {path.name} have sha256 {digest[:12]}..., manifest says "
            f"{str(entry.get('sha256'))[:12]}...; re-run python -m models.convert"
        )
    model = build_model(key)
    try:
        model.load_state_dict(load(blob), strict=True)
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"weights {path.name} do not fit the {key} module: {str(exc).splitlines()[0]}") from exc
    model.eval()
    model.requires_grad_(False)
    model.to(torch.device(device))
    model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    log.debug("weights %s: %s (sha256 %s...) on %s", key, path, digest[:12], torch.device(device))
    return model
