"""R-ResNet: RoNIN's ResNet1D-18, with RoNIN's module names so its published state_dicts load as they are."""
from __future__ import annotations

import re
from typing import Any, Callable, Iterable

import torch
from torch import nn

from .config import RResNetConfig
from .head import head_for


def _norm(channels: int, deploy: bool) -> nn.Module:
    return nn.Identity() if deploy else nn.BatchNorm1d(channels)


class BasicBlock1D(nn.Module):
    """RoNIN's BasicBlock1D; in deploy form each BN is folded into the conv before it."""

    expansion = 1
    PLANAR = True  # rank-agnostic forward: its 2-D twin computes the same on [B, C, 1, L] (export.cpu_form)

    def __init__(self, c_in: int, c_out: int, stride: int, kernel_size: int, deploy: bool = False) -> None:
        super().__init__()
        pad = kernel_size // 2
        self.conv1 = nn.Conv1d(c_in, c_out, kernel_size, stride, pad, bias=deploy)
        self.bn1 = _norm(c_out, deploy)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel_size, 1, pad, bias=deploy)
        self.bn2 = _norm(c_out, deploy)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv1d(c_in, c_out, 1, stride, bias=deploy), _norm(c_out, deploy))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        identity = x if self.downsample is None else self.downsample(x)
        return self.relu(out + identity)


class RResNet(nn.Module):
    """ResNet1D-18 + FCOutputModule(512, trans 128, in_dim 7, fc 512, dropout 0.5)."""

    def __init__(self, config: RResNetConfig | None = None, *, deploy: bool = False) -> None:
        super().__init__()
        self.config = config = config or RResNetConfig()
        self.deploy = deploy
        self.input_block = nn.Sequential(
            nn.Conv1d(config.in_channels, config.base_width, 7, 2, 3, bias=deploy),
            _norm(config.base_width, deploy),
            nn.ReLU(inplace=True),
            nn.MaxPool1d(3, 2, 1),
        )
        groups = []
        c_in = config.base_width
        for width, size, stride in zip(config.widths, config.group_sizes, config.strides):
            blocks = [
                BasicBlock1D(c_in if i == 0 else width, width, stride if i == 0 else 1, config.kernel_size, deploy)
                for i in range(size)
            ]
            groups.append(nn.Sequential(*blocks))
            c_in = width
        self.residual_groups = nn.Sequential(*groups)
        self.output_block = head_for(config, c_in, deploy=deploy)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.output_block(self.residual_groups(self.input_block(x)))


def rresnet_layout(keys: Iterable[str], shape_of: Callable[[str, int], tuple]) -> tuple[dict[str, Any], str, int]:
    """RResNetConfig fields (all but the window), the form and the head's input length of a state_dict with RoNIN's
    module names (`shape_of(key, ndim)` gives a tensor's shape, raising if it is missing or of another rank)."""
    keys = list(keys)
    form = "deploy" if "input_block.0.bias" in keys else "train"
    groups: dict[int, set[int]] = {}
    for key in keys:
        if m := re.match(r"residual_groups\.(\d+)\.(\d+)\.", key):
            groups.setdefault(int(m[1]), set()).add(int(m[2]))
    if not groups:
        raise KeyError("missing tensors residual_groups.*")
    base = shape_of("input_block.0.weight", 3)
    conv1 = shape_of("residual_groups.0.0.conv1.weight", 3)
    trans = shape_of("output_block.transition.0.weight", 3)
    fc0 = shape_of("output_block.fc.0.weight", 2)
    fields = dict(
        in_channels=base[1], base_width=base[0], kernel_size=conv1[2],
        group_sizes=tuple(len(groups[g]) for g in sorted(groups)), head_transition=trans[0],
        head_fc=fc0[0], out_dim=shape_of("output_block.fc.6.weight", 2)[0],
    )
    return fields, form, fc0[1] // trans[0]
