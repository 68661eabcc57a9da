"""Shared layers: the reference's Conv -> GroupNorm -> LeakyReLU block and its group rule."""

from __future__ import annotations

import torch.nn as nn


def group_count(channels: int) -> int:
    """The reference's GroupNorm groups: the largest of 32, 16, 8, 4, 2 that divides ``channels``
    and leaves at least 8 channels per group (fixture README section 1)."""
    for g in (32, 16, 8, 4, 2):
        if channels % g == 0 and channels // g >= 8:
            return g
    raise ValueError(f"no GroupNorm group count for {channels} channels (need >= 16 channels)")


class ConvBlock(nn.Module):
    """Conv2d (+ GroupNorm) (+ LeakyReLU 0.2); state-dict keys ``conv.*`` and ``norm.*``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, padding: int = 0, stride: int = 1,
                 dilation: int = 1, norm: bool = True, act: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=padding, dilation=dilation)
        self.norm = nn.GroupNorm(group_count(out_channels), out_channels) if norm else None
        self.act = nn.LeakyReLU(0.2) if act else None

    def forward(self, x):
        x = self.conv(x)
        if self.norm is not None:
            x = self.norm(x)
        if self.act is not None:
            x = self.act(x)
        return x
