"""DPAA, Dual-Path Adaptive Attention: the module, its export forms (2-D, streamlined, planar) and its
checkpoint keys. The forms compute the same numbers in the ops each runtime runs fastest (docs/performance.md)."""
from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from .layers import conv2d_from_conv1d, linear_from_conv1x1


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

    def thop_flops(self, inputs: tuple, output: torch.Tensor) -> int:
        """What thop counts for AdaptiveAvg/MaxPool1d(1): (kernel + 1) per output element (the profiler asks)."""
        return (inputs[0].shape[-1] + 1) * output.numel()


class DPAA(nn.Module):
    """Dual-Path Adaptive Attention: alpha * (x * w_channel) + beta * (x * w_temporal), alpha + beta = 1.

    Export forms, the same numbers in other ops: `DPAA2d` (2-D pools only, for the mobile EPs), `StreamlinedDPAA`
    (ONNX Runtime's fast CPU ops, 1-D), `PlanarDPAA` (2-D, for ORT's int8 kernels); `form(...)` picks one.
    Checkpoint keys: `fc1.weight` (hidden x channels x 1) tells the reduction, `temporal.weight` the kernel
    (`settings_from_state_dict`).
    """

    DEFAULT_REDUCTION = 32

    def __init__(self, channels: int, reduction: int = DEFAULT_REDUCTION, kernel_size: int = 7) -> None:
        super().__init__()
        hidden = self.hidden_width(channels, reduction)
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

    @staticmethod
    def hidden_width(channels: int, reduction: int) -> int:
        """The width of the shared channel MLP."""
        return max(1, channels // reduction)

    @classmethod
    def settings_from_state_dict(cls, shape_of: Any, prefix: str, channels: int) -> dict[str, int]:
        """`reduction` (only when not the default's) and `kernel_size` of the DPAA whose keys start with `prefix`,
        from its tensors' shapes (`shape_of(key, ndim)`)."""
        hidden = shape_of(f"{prefix}fc1.weight", 3)[0]
        settings = {"kernel_size": shape_of(f"{prefix}temporal.weight", 3)[2]}
        if cls.hidden_width(channels, cls.DEFAULT_REDUCTION) != hidden:
            settings["reduction"] = max(1, channels // hidden)
        return settings

    def form(self, *, planar: bool, for_mobile: bool = False) -> nn.Module:
        """This block in an export form: DPAA2d (`for_mobile`), PlanarDPAA (`planar`), else StreamlinedDPAA."""
        if for_mobile:
            return DPAA2d(self)
        return PlanarDPAA(self) if planar else StreamlinedDPAA(self)


class DPAA2d(nn.Module):
    """DPAA on [B, C, 1, L] tensors with NNAPI/CoreML-friendly reductions (same numbers as DPAA)."""

    def __init__(self, dpaa: DPAA) -> None:
        super().__init__()
        self.fc1 = conv2d_from_conv1d(dpaa.fc1)
        self.fc2 = conv2d_from_conv1d(dpaa.fc2)
        self.temporal = conv2d_from_conv1d(dpaa.temporal)
        alpha_beta = torch.softmax(dpaa.fusion_logits.detach(), dim=0)
        self.alpha, self.beta = float(alpha_beta[0]), float(alpha_beta[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        channels, length = x.shape[1], x.shape[3]
        avg_t = F.avg_pool2d(x, (1, length))  # AveragePool over (1, L): [B, C, 1, 1]
        max_t = F.max_pool2d(x, (1, length))  # MaxPool over (1, L): [B, C, 1, 1]
        w_c = torch.sigmoid(self.fc2(F.relu(self.fc1(avg_t))) + self.fc2(F.relu(self.fc1(max_t))))
        xt = x.transpose(1, 2)  # [B, 1, C, L]: channels become the pooled axis
        mean_c = F.avg_pool2d(xt, (channels, 1))  # [B, 1, 1, L]
        max_c = F.max_pool2d(xt, (channels, 1))  # [B, 1, 1, L]
        w_t = torch.sigmoid(self.temporal(torch.cat([mean_c, max_c], dim=1)))
        return self.alpha * (x * w_c) + self.beta * (x * w_t)


class StreamlinedDPAA(nn.Module):
    """DPAA on [B, C, L] with the same weights, in the ops ONNX Runtime's CPU provider runs fastest.

    Why these ops (measured in docs/performance.md, `benchmarks/bench_dpaa_ops.py`): a 1x1 Conv1d on [B, C, 2]
    loops over the batch where a Gemm on the [2B, C] rows does not, and the broadcast Add of [B, C, 1] and
    [B, 1, L] and the Mul by alpha cost several times the same sum as a K = 2 product
    [alpha w_c | 1] @ [1 ; beta w_t].
    """

    def __init__(self, dpaa: DPAA) -> None:
        super().__init__()
        self.fc1 = linear_from_conv1x1(dpaa.fc1)
        self.fc2 = linear_from_conv1x1(dpaa.fc2)
        self.temporal = copy.deepcopy(dpaa.temporal)
        alpha_beta = torch.softmax(dpaa.fusion_logits.detach(), dim=0)
        self.alpha, self.beta = float(alpha_beta[0]), float(alpha_beta[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        channels = self.fc1.in_features
        pooled = torch.stack([x.mean(dim=2), x.amax(dim=2)], dim=1)  # [B, 2, C]: the avg and max rows
        # both rows through the shared MLP as one GEMM per layer; fc2 is linear, so the sum of its two
        # output rows is fc2(r_avg) + fc2(r_max)
        hidden = F.relu(self.fc1(pooled.reshape(-1, channels)))
        w_c = torch.sigmoid(self.fc2(hidden).reshape(-1, 2, channels).sum(dim=1, keepdim=True))  # [B, 1, C]
        stats_c = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)  # [B, 2, L]
        w_t = torch.sigmoid(self.temporal(stats_c))  # [B, 1, L]
        coeffs = F.pad(w_c * self.alpha, (0, 0, 0, 1), value=1.0).transpose(1, 2)  # [B, C, 2] = [alpha w_c | 1]
        mix = F.pad(w_t * self.beta, (0, 0, 1, 0), value=1.0)  # [B, 2, L] = [1 ; beta w_t]
        return x * torch.matmul(coeffs, mix)  # x * (alpha w_c + beta w_t)


class PlanarDPAA(DPAA2d):
    """DPAA on [B, C, 1, L] with DPAA2d's 2-D weights, in ops ONNX Runtime's int8 kernels keep in NHWC.

    The time pools are Average/MaxPool over (1, L), which ORT runs as uint8 NHWC pools (a ReduceMax or
    a float ReduceMean between quantized convs is slower); fc1 and fc2 run once on ``[avg | max]``
    (fc2 is linear: the sum of its two columns is fc2(r_avg) + fc2(r_max)), and the result is
    ``x * (alpha * w_c + beta * w_t)``.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        length = x.shape[3]
        pooled = torch.cat([F.avg_pool2d(x, (1, length)), F.max_pool2d(x, (1, length))], dim=3)  # [B, C, 1, 2]
        w_c = torch.sigmoid(self.fc2(F.relu(self.fc1(pooled))).sum(dim=3, keepdim=True))  # [B, C, 1, 1]
        stats_c = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], dim=1)  # [B, 2, 1, L]
        w_t = torch.sigmoid(self.temporal(stats_c))  # [B, 1, 1, L]
        return x * (w_c * self.alpha + w_t * self.beta)
