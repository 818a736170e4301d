"""The dms part of an output folder's provenance: which weight files a configuration runs, and the block of a
run's ``summary.json`` (:func:`control.infra.provenance.build_provenance` with the dms configuration, the input
and the models).

The weights are named by the converter's manifest (``models/weights/manifest.json``: file, SHA-256, the
MediaPipe file it was converted from and that file's SHA-256); the loader refuses a file whose hash differs,
so the manifest's hash is the hash of what ran. Reading the manifest needs no torch.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from control.infra.provenance import Invocation, build_provenance, file_identity
from dms.config import DmsConfig
from dms.face import FaceStageConfig
from models.loading import WEIGHTS_DIR


def model_keys(face: FaceStageConfig) -> tuple[str, ...]:
    """The weight files a face-stage configuration loads (the detector, then the landmark networks)."""
    if face.landmark_model == "attention":
        return ("blazeface_short", "attention_mesh")
    return ("blazeface_short", "facemesh", *(("iris_landmark",) if face.refine_eyes else ()))


def models_identity(face: FaceStageConfig, weights_dir: Path = WEIGHTS_DIR) -> list[dict[str, Any]]:
    """Name, file, SHA-256 and origin of each weight file ``face`` runs, from the manifest (an entry the
    manifest lacks, or an unreadable manifest, is named with ``error``)."""
    try:
        manifest = json.loads((weights_dir / "manifest.json").read_text(encoding="utf-8"))["models"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return [{"name": k, "error": f"weight manifest unreadable: {exc}"} for k in model_keys(face)]
    out: list[dict[str, Any]] = []
    for key in model_keys(face):
        entry = manifest.get(key) if isinstance(manifest, Mapping) else None
        if not isinstance(entry, Mapping):
            out.append({"name": key, "error": "not in the weight manifest"})
            continue
        out.append(
            {
                "name": key,
                "file": entry.get("file"),
                "sha256": entry.get("sha256"),
                "parameters": entry.get("parameters"),
                "converted_from": entry.get("source"),
                "converted_from_sha256": entry.get("source_sha256"),
                "wheel": entry.get("wheel"),
            }
        )
    return out


def run_provenance(
    cfg: DmsConfig,
    invocation: Invocation,
    *,
    source: Path | None,
    camera: int | None = None,
    frame_count: int | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``provenance`` block of one dms run over ``source`` (a file or image folder; ``camera`` otherwise);
    ``extra`` adds named blocks (e.g. the face path that ran)."""
    inputs = [file_identity(source, frame_count=frame_count)] if source is not None else [{"camera": camera}]
    return build_provenance(
        invocation,
        config=dataclasses.asdict(cfg),
        defaults=dataclasses.asdict(DmsConfig()),
        inputs=inputs,
        models=models_identity(cfg.face),
        extra=extra,
    )
