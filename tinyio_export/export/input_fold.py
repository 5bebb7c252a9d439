"""The input's offset and per-channel scale folded into the conv that reads it: a rewrite exact in real numbers.

The window holds gyro (rad/s, about +-0.5 walking) and accel (m/s^2, gravity's 9.8 on the vertical axis) in one
tensor, and the first conv reads them through one set of weights. In reduced precision that costs twice:

* int8 gives the conv's input one scale: sized for 9.8 +- a few m/s^2, it leaves the gyroscope a few steps;
* the fused stem's bias cancels the gravity term (the folded BatchNorm subtracted its mean): two large numbers,
  each rounded to fp16, whose difference is what the network reads, the same error in every window.

`InputAffineConv` computes the same conv as ``conv'((pad(x) - offset) / scale)`` with ``W' = W * scale`` (per input
channel) and ``b' = b + sum(W * offset)``: the zero padding is applied first, explicitly, so a padded sample is
``-offset / scale`` after the shift, i.e. 0 before it, and the output is the original one exactly (in real numbers;
in float, to rounding). The conv then sees centred channels of similar range: one int8 scale serves them all,
and the bias no longer carries gravity. `input_statistics` picks offset and scale from calibration windows
(powers of two for the scale, so the scaling itself rounds nothing); `fold_input_affine` replaces a model's first
conv (TinyIO's stem, R-ResNet's input block).
"""
from __future__ import annotations

import copy
import math
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

# The contract's channels: gyro xyz (rad/s) then accel xyz (m/s^2) in a gravity-aligned frame, gravity on the last.
# The scales are the powers of two nearest each channel's standard deviation on the bundled calibration split
# (`input_statistics`: 1, 1, 0.5 rad/s; 2, 2, 4 m/s^2). Fixed, not measured per export, so that a checkpoint's
# folded graph depends on the checkpoint alone (verify re-exports it to compare). The offset is standard gravity
# rounded to fp16 (9.8046875): with a power-of-two scale the shift -offset / scale is exact in fp16 too, so an fp16
# file adds no constant error to every window's input.
CONTRACT_OFFSET = (0.0, 0.0, 0.0, 0.0, 0.0, 9.8046875)
CONTRACT_SCALE = (1.0, 1.0, 0.5, 2.0, 2.0, 4.0)


class InputAffineConv(nn.Module):
    """`conv` (Conv1d or Conv2d on [B, C, 1, L], groups 1, zero padding along the last axis only) computed as
    ``conv'((pad(x) - offset) / scale)``, with the offset and scale folded into conv' (module docstring).

    The module is rank-agnostic (its shift and scale broadcast over any trailing axes), so the CPU graph forms
    turn its conv into a 2-D twin as they do any other.
    """

    def __init__(self, conv: nn.Module, offset: Sequence[float], scale: Sequence[float]) -> None:
        super().__init__()
        if not isinstance(conv, (nn.Conv1d, nn.Conv2d)) or conv.groups != 1 or conv.padding_mode != "zeros" \
                or isinstance(conv.padding, str):
            raise ValueError(f"InputAffineConv needs a plain zero-padded Conv1d/Conv2d, not {conv}")
        if any(p != 0 for p in conv.padding[:-1]):
            raise ValueError(f"InputAffineConv pads the last axis only; {conv} pads {conv.padding}")
        c = conv.in_channels
        off = torch.as_tensor(np.asarray(offset, np.float64)).reshape(-1)
        sc = torch.as_tensor(np.asarray(scale, np.float64)).reshape(-1)
        if off.numel() != c or sc.numel() != c or not bool(torch.all(sc > 0)) \
                or not bool(torch.all(torch.isfinite(off))) or not bool(torch.all(torch.isfinite(sc))):
            raise ValueError(f"offset and scale need {c} finite values each (scale > 0), got {offset}, {scale}")
        self.padding = int(conv.padding[-1])
        weight = conv.weight.detach().to(torch.float64)
        bias = conv.bias.detach().to(torch.float64) if conv.bias is not None else torch.zeros(conv.out_channels,
                                                                                              dtype=torch.float64)
        view = (1, c) + (1,) * (weight.dim() - 2)
        self.conv = copy.deepcopy(conv)
        self.conv.padding = (0,) * (weight.dim() - 2)
        if self.conv.bias is None:
            self.conv.bias = nn.Parameter(torch.zeros(conv.out_channels, dtype=conv.weight.dtype))
        dtype = conv.weight.dtype
        with torch.no_grad():
            self.conv.weight.copy_((weight * sc.reshape(view)).to(dtype))
            folded = bias + (weight * off.reshape(view)).sum(dim=tuple(range(1, weight.dim())))
            self.conv.bias.copy_(folded.to(dtype))
        self.register_buffer("inv_scale", (1.0 / sc).to(dtype))
        self.register_buffer("shift", (-off / sc).to(dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        view = (1, -1) + (1,) * (x.dim() - 2)
        x = F.pad(x, (self.padding, self.padding))
        return self.conv(x * self.inv_scale.reshape(view) + self.shift.reshape(view))


def _power_of_two(value: float) -> float:
    return float(2.0 ** round(math.log2(value)))


def input_statistics(windows: np.ndarray | None, in_channels: int = 6) -> tuple[list[float], list[float]]:
    """Per-channel (offset, scale) for the fold: the mean of each channel over `windows` (N, C, L) and its
    standard deviation about that mean, rounded to a power of two. Without usable windows (None, empty, or
    non-finite) the contract's constants (`CONTRACT_OFFSET`, `CONTRACT_SCALE`)."""
    if windows is not None and len(windows) and windows.shape[1] == in_channels:
        x = np.asarray(windows, np.float64).transpose(1, 0, 2).reshape(in_channels, -1)
        if np.all(np.isfinite(x)):
            mean = x.mean(axis=1)
            std = x.std(axis=1)
            offset = [float(np.float16(m)) for m in mean]  # exactly representable in fp16: the shift rounds less
            scale = [_power_of_two(s) if s > 1e-6 else 1.0 for s in std]
            return offset, scale
    if in_channels == len(CONTRACT_OFFSET):
        return list(CONTRACT_OFFSET), list(CONTRACT_SCALE)
    return [0.0] * in_channels, [1.0] * in_channels


def fold_input_affine(model: nn.Module, offset: Sequence[float], scale: Sequence[float]) -> nn.Module:
    """A copy of `model` whose first conv (the one reading the input: TinyIO's stem, R-ResNet's input block) is an
    `InputAffineConv` with `offset` and `scale`; the input model is untouched. Refuses a model whose first conv
    does not read all of the input's channels."""
    folded = copy.deepcopy(model).eval()
    for parent in folded.modules():
        for name, child in parent.named_children():
            if isinstance(child, (nn.Conv1d, nn.Conv2d)):
                if child.in_channels != len(offset):
                    raise ValueError(f"the first conv ({name}) has {child.in_channels} input channels, "
                                     f"not {len(offset)}")
                setattr(parent, name, InputAffineConv(child, offset, scale))
                return folded
    raise ValueError("the model has no conv")
