"""TinyIO's own blocks: the reparameterizable RepBlock and the DPAA attention."""
from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn
from torch.nn import functional as F


def conv_bn(c_in: int, c_out: int, kernel_size: int, stride: int, padding: int) -> nn.Sequential:
    """A bias-free Conv1d followed by BatchNorm1d, as one branch of a RepBlock."""
    return nn.Sequential(
        OrderedDict(
            conv=nn.Conv1d(c_in, c_out, kernel_size, stride, padding, bias=False),
            bn=nn.BatchNorm1d(c_out),
        )
    )


class RepBlock(nn.Module):
    """RepVGG block in 1-D: ReLU(BN(conv_k3 x) + BN(conv_k1 x) + x) in training form.

    The identity term exists only when c_in == c_out and stride == 1; it is plain x (the paper's
    X + phi(X) + psi(X)) or, with `identity_bn=True`, BN(x) as in RepVGG. In deploy form the three
    branches are one k3 conv with bias (`fused`); `tinyio_export.reparam` does the conversion.
    """

    def __init__(
        self, c_in: int, c_out: int, stride: int = 1, *, identity_bn: bool = False, deploy: bool = False
    ) -> None:
        super().__init__()
        self.c_in, self.c_out, self.stride = c_in, c_out, stride
        self.act = nn.ReLU()
        if deploy:
            self.fused = nn.Conv1d(c_in, c_out, 3, stride, 1, bias=True)
        else:
            self.conv3 = conv_bn(c_in, c_out, 3, stride, 1)
            self.conv1 = conv_bn(c_in, c_out, 1, stride, 0)
            if not self.has_identity:
                self.identity = None
            else:
                self.identity = nn.BatchNorm1d(c_in) if identity_bn else nn.Identity()

    @property
    def has_identity(self) -> bool:
        return self.c_in == self.c_out and self.stride == 1

    @property
    def is_fused(self) -> bool:
        return hasattr(self, "fused")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.is_fused:
            return self.act(self.fused(x))
        y = self.conv3(x) + self.conv1(x)
        if self.identity is not None:
            y = y + self.identity(x)
        return self.act(y)


class TemporalPool(nn.Module):
    """Mean or max over time with keepdim: AdaptiveAvg/MaxPool1d(1) written with mean/amax.

    A module (not a bare call) so the profiler counts it as thop counts the adaptive pools the paper
    uses; amax because AdaptiveMaxPool1d does not lower for ExecuTorch.
    """

    def __init__(self, mode: str) -> None:
        super().__init__()
        if mode not in ("avg", "max"):
            raise ValueError(f"mode must be 'avg' or 'max', not {mode!r}")
        self.mode = mode

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mean(dim=2, keepdim=True) if self.mode == "avg" else x.amax(dim=2, keepdim=True)


class DPAA(nn.Module):
    """Dual-Path Adaptive Attention: alpha * (x * w_channel) + beta * (x * w_temporal), alpha + beta = 1."""

    def __init__(self, channels: int, reduction: int = 32, kernel_size: int = 7) -> None:
        super().__init__()
        hidden = max(1, channels // reduction)
        self.fc1 = nn.Conv1d(channels, hidden, 1)  # W1, shared by the avg and max paths
        self.fc2 = nn.Conv1d(hidden, channels, 1)  # W2
        self.temporal = nn.Conv1d(2, 1, kernel_size, padding=kernel_size // 2)  # W3
        self.fusion_logits = nn.Parameter(torch.zeros(2))  # softmax keeps alpha + beta = 1
        self.avg_t = TemporalPool("avg")
        self.max_t = TemporalPool("max")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        avg_t, max_t = self.avg_t(x), self.max_t(x)
        w_c = torch.sigmoid(self.fc2(F.relu(self.fc1(avg_t))) + self.fc2(F.relu(self.fc1(max_t))))
        stats_c = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)
        w_t = torch.sigmoid(self.temporal(stats_c))
        alpha_beta = torch.softmax(self.fusion_logits, dim=0)
        return alpha_beta[0] * (x * w_c) + alpha_beta[1] * (x * w_t)


class LIOB(nn.Module):
    """Lightweight Inertial Odometry Block: RepBlock, then DPAA (or nothing when DPAA is ablated)."""

    def __init__(self, rep: RepBlock, attn: nn.Module) -> None:
        super().__init__()
        self.rep = rep
        self.attn = attn

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.attn(self.rep(x))
