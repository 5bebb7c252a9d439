"""Plain layers' other forms: the 2-D twin of a 1-D layer, a 1x1 conv as a Linear, a conv split per sensor.

What every block's export forms are made of (`repblock`, `dpaa`, `tinyio_export.export`): each function returns a
new module with the same weights that computes the same thing on the other layout.
"""
from __future__ import annotations

import copy

import torch
from torch import nn


def conv2d_from_conv1d(conv: nn.Conv1d) -> nn.Conv2d:
    """The Conv2d with a (1, k) kernel that computes `conv` on [B, C, 1, L] (same weights)."""
    if isinstance(conv.padding, str):
        raise ValueError(f"Conv1d with padding={conv.padding!r} is not supported by the mobile rewrite")
    new = nn.Conv2d(conv.in_channels, conv.out_channels, (1, conv.kernel_size[0]), (1, conv.stride[0]),
                    (0, conv.padding[0]), (1, conv.dilation[0]), conv.groups, conv.bias is not None,
                    padding_mode=conv.padding_mode)
    with torch.no_grad():
        new.weight.copy_(conv.weight.unsqueeze(2))
        if conv.bias is not None:
            new.bias.copy_(conv.bias)
    return new.to(conv.weight.dtype)


def maxpool2d_from_maxpool1d(pool: nn.MaxPool1d) -> nn.MaxPool2d:
    """The MaxPool2d over (1, k) that computes `pool` on [B, C, 1, L]."""
    k, s, p, d = (
        v[0] if isinstance(v, tuple) else v for v in (pool.kernel_size, pool.stride, pool.padding, pool.dilation)
    )
    return nn.MaxPool2d((1, k), (1, s), (0, p), (1, d), ceil_mode=pool.ceil_mode)


def batchnorm2d_from_batchnorm1d(bn: nn.BatchNorm1d) -> nn.BatchNorm2d:
    """A BatchNorm2d with the same affine parameters and running statistics (eval mode)."""
    new = nn.BatchNorm2d(bn.num_features, bn.eps, bn.momentum, bn.affine, bn.track_running_stats)
    new.load_state_dict(bn.state_dict())
    return new.to(bn.running_mean.dtype if bn.running_mean is not None else torch.float32).eval()


def linear_from_conv1x1(conv: nn.Conv1d) -> nn.Linear:
    """The nn.Linear that computes a kernel-1 Conv1d on the channel rows of a [N, C] matrix (same weights)."""
    linear = nn.Linear(conv.in_channels, conv.out_channels, bias=conv.bias is not None)
    with torch.no_grad():
        linear.weight.copy_(conv.weight[:, :, 0])
        if conv.bias is not None:
            linear.bias.copy_(conv.bias)
    return linear.to(conv.weight.dtype)


class Planar(nn.Module):
    """Runs a 2-D block on a 1-D tensor: [B, C, L] -> unsqueeze -> block2d -> squeeze -> [B, C', L']."""

    def __init__(self, block2d: nn.Module) -> None:
        super().__init__()
        self.block = block2d

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x.unsqueeze(2)).squeeze(2)


# The input's sensors, as channel ranges of imu (the `tinyio.channels` order: gyro xyz, accel xyz).
SENSOR_CHANNELS = ((0, 3), (3, 6))


class PerSensorConv(nn.Module):
    """A conv on the raw input as one conv per sensor, summed: conv(x) = sum_s conv_s(x[:, s]) (bias on the last).

    The same function and the same weights, split along the input channels: int8 then quantizes each
    sensor's slice with its own scale (gyro rad/s and accel m/s^2 cannot share one uint8 scale), so the
    stem conv can be quantized instead of kept float.
    """

    def __init__(self, conv: nn.Module, sensors: tuple[tuple[int, int], ...] = SENSOR_CHANNELS) -> None:
        super().__init__()
        if not isinstance(conv, (nn.Conv1d, nn.Conv2d)) or conv.groups != 1:
            raise ValueError(f"PerSensorConv needs a plain Conv1d/Conv2d, not {conv}")
        contiguous = all(a[1] == b[0] for a, b in zip(sensors, sensors[1:]))
        if sensors[0][0] != 0 or sensors[-1][1] != conv.in_channels or not contiguous:
            raise ValueError(f"sensor channel ranges {sensors} do not tile the conv's "
                             f"{conv.in_channels} input channels")
        self.sensors = tuple(sensors)
        self.parts = nn.ModuleList()
        for i, (lo, hi) in enumerate(sensors):
            part = copy.deepcopy(conv)
            part.in_channels = hi - lo
            part.weight = nn.Parameter(conv.weight.detach()[:, lo:hi].clone())
            if conv.bias is not None and i < len(sensors) - 1:
                part.bias = None
            self.parts.append(part)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = None
        for (lo, hi), part in zip(self.sensors, self.parts):
            y = part(x[:, lo:hi])
            out = y if out is None else out + y
        return out


def split_input_conv(model: nn.Module, in_channels: int) -> nn.Module:
    """Replace (in place) the model's first conv, the one reading the input, by its PerSensorConv.

    TinyIO's stem and R-ResNet's input block are defined (and run) first, so the first conv in module
    order is the one that reads the raw window; anything else is refused.
    """
    for parent in model.modules():
        for name, child in parent.named_children():
            if isinstance(child, (nn.Conv1d, nn.Conv2d)):
                if child.in_channels != in_channels:
                    raise ValueError(f"the first conv ({name}) has {child.in_channels} input channels, "
                                     f"not {in_channels}")
                setattr(parent, name, PerSensorConv(child))
                return model
    raise ValueError("the model has no conv")
