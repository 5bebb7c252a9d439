"""R-ResNet: RoNIN's ResNet1D-18, with RoNIN's module names so its published state_dicts load as they are."""
from __future__ import annotations

import torch
from torch import nn

from .config import RResNetConfig
from .head import head_for


def _norm(channels: int, deploy: bool) -> nn.Module:
    return nn.Identity() if deploy else nn.BatchNorm1d(channels)


class BasicBlock1D(nn.Module):
    """RoNIN's BasicBlock1D; in deploy form each BN is folded into the conv before it."""

    expansion = 1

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
            blocks = [BasicBlock1D(c_in if i == 0 else width, width, stride if i == 0 else 1, config.kernel_size, deploy)
                      for i in range(size)]
            groups.append(nn.Sequential(*blocks))
            c_in = width
        self.residual_groups = nn.Sequential(*groups)
        self.output_block = head_for(config, c_in, deploy=deploy)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.output_block(self.residual_groups(self.input_block(x)))
