"""Helpers shared by the model tests."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

from models import native
from models.layers import BlazeBlock


def random_blaze_block(cin: int, cout: int, stride: int, size: int, act: str, consume: bool, seed: int) -> BlazeBlock:
    """A BlazeBlock with every parameter uniform in [-0.5, 0.5] (PReLU slopes included, so negative inputs
    matter) and its derived depthwise buffers rebuilt."""
    torch.manual_seed(seed)
    block = BlazeBlock(cin, cout, stride, size, act, consume_input=consume)
    with torch.no_grad():
        for p in block.parameters():
            p.uniform_(-0.5, 0.5)
    block.dw.refresh()
    return block


@contextmanager
def kernel_level(level: str) -> Iterator[str]:
    """The native kernels of this process switched to ISA ``level`` (models.native.select_isa) inside the block,
    the previous level restored after it."""
    before = native.active_isa()
    native.select_isa(level)
    try:
        yield level
    finally:
        native.select_isa(before)
