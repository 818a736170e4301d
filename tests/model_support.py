"""Helpers shared by the model tests."""

from __future__ import annotations

import torch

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
