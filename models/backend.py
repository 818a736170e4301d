"""Opening a network for an inference backend: the device, the weights and the native kernels, done once.

Every torch backend (``models.pipeline.TorchBackend``, ``models.iris.TorchIrisBackend``,
``models.attention.TorchAttentionBackend``) starts the same way: resolve the device spec, load its network from
the weights folder, and switch it to the native operators on the CPU when wanted (models/native.py).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn

from models import native
from models.device import select_device
from models.loading import load_model
from models.native import NativeStatus

log = logging.getLogger("hmvfas.models")


def enable_native(wanted: bool, *models: nn.Module) -> NativeStatus:
    """``models.native.enable`` on each CPU model when ``wanted``; the status of the last (all share one
    library), or why nothing was switched. A library not built yet is built in the background (models stay
    on torch's operators in this process meanwhile; ``make venv`` builds it at install). With ``-v`` one line
    per network says whether it uses them and why not."""
    status = NativeStatus(False, "no CPU model")
    for model in models:
        if not wanted:
            status = NativeStatus(False, "disabled by configuration ([face] native_kernels = false)")
        elif next(model.parameters()).device.type == "cpu":
            status = native.enable(model, background=True)
        else:
            status = NativeStatus(False, f"on {next(model.parameters()).device} (native kernels are CPU only)")
        log.debug(
            "native kernels for %s: %s (%s)", type(model).__name__, "used" if status.available else "not used",
            status.reason,
        )
    return status


def open_net(
    name: str, device: str | torch.device, weights_dir: Path, native_wanted: bool
) -> tuple[torch.device, nn.Module, NativeStatus]:
    """(device, the network ``name`` loaded on it, the native status): ``device`` is a torch device or a spec
    for :func:`models.device.select_device` ("auto", "cpu", "cuda:0")."""
    dev = device if isinstance(device, torch.device) else select_device(device)
    net = load_model(name, dev, weights_dir)
    return dev, net, enable_native(native_wanted, net)
