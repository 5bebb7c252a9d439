"""The CPU graph form of the plain ONNX file: the same network, arranged for ONNX Runtime's fast CPU kernels.

Two facts measured on ONNX Runtime 1.32's CPU provider (docs/performance.md) shape it:

* 2-D convolutions run through its blocked-layout (NCHWc) kernels, 1-D ones through im2col + GEMM: the
  same conv is faster as a Conv2d with a (1, k) kernel on a [B, C, 1, L] tensor.
* A broadcast multiply of a [B, C, L] tensor by a [B, C, 1] or [B, 1, L] one costs about 5 us at TinyIO's
  sizes (a loop over C spans of L elements), a same-shape one under 1 us, and most of DPAA's time is
  such broadcasts.

So `to_cpu_form` returns a copy in which

* every conv block (a RepBlock, fused or not; R-ResNet's BasicBlock1D and its input block; a bare
  MaxPool1d) runs as its 2-D twin on ``x.unsqueeze(2)`` and is squeezed back after the block, so a
  block's conv, BN and ReLU stay together for ONNX Runtime's fusions;
* every DPAA computes ``x * (alpha * w_c + beta * w_t)`` (`StreamlinedDPAA`): its shared MLP as one
  Gemm per layer on the ``[avg; max]`` rows, and the broadcast sum as a K = 2 MatMul
  ``[alpha w_c | 1] @ [1 ; beta w_t]``, then one same-shape Mul, instead of four broadcast multiplies
  and an add.

The result equals the input model up to float rounding (checked at export); the file contract (imu
[batch, 6, window] -> velocity [batch, 2]) and every parameter are unchanged. DPAA stays in 1-D, where
its channel mean becomes the batch-invariant MatMul of `export.onnx`.

The int8 file's source (graph form ``cpu-int8``) goes two steps further, for ONNX Runtime's int8 kernels:

* ``planar_attention=True`` runs DPAA on [B, C, 1, L] too (`PlanarDPAA`), so that all the stages are one
  2-D region: ORT runs quantized convs in NHWC, and each 1-D DPAA between them cost a pair of layout
  Transposes (87 in the int8 graph, 2 now);
* ``per_sensor_stem=True`` writes the stem conv as a gyro conv plus an accel conv (`PerSensorConv`), so
  int8 gives each sensor its own input scale and the stem can be quantized; a float stem left its max
  pool on ORT's slow uint8 NCHW pooling path (~1 ms at batch 20).

Measured on the demo checkpoint (docs/performance.md) the int8 file from this form is faster at every
batch size and closer to fp32 in ATE; the fp32 file keeps DPAA in 1-D (its planar form measured 3-7 %
slower) and one stem conv.
"""
from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn import functional as F

from ..nets.blocks import DPAA, LIOB, RepBlock
from ..nets.rresnet import BasicBlock1D
from .mobile import DPAA2d, conv2d_from_conv1d, maxpool2d_from_maxpool1d

# Modules whose forward is written with rank-agnostic ops, so that their 2-D twin runs on [B, C, 1, L].
_PLANAR_BLOCKS = (RepBlock, BasicBlock1D)
_PLANAR_LEAVES = (nn.Conv1d, nn.BatchNorm1d, nn.MaxPool1d, nn.ReLU, nn.Identity)


def batchnorm2d_from_batchnorm1d(bn: nn.BatchNorm1d) -> nn.BatchNorm2d:
    """A BatchNorm2d with the same affine parameters and running statistics (eval mode)."""
    new = nn.BatchNorm2d(bn.num_features, bn.eps, bn.momentum, bn.affine, bn.track_running_stats)
    new.load_state_dict(bn.state_dict())
    return new.to(bn.running_mean.dtype if bn.running_mean is not None else torch.float32).eval()


def _to_2d(module: nn.Module) -> nn.Module:
    if isinstance(module, DPAA):
        return PlanarDPAA(module)
    if isinstance(module, nn.Conv1d):
        return conv2d_from_conv1d(module)
    if isinstance(module, nn.BatchNorm1d):
        return batchnorm2d_from_batchnorm1d(module)
    if isinstance(module, nn.MaxPool1d):
        return maxpool2d_from_maxpool1d(module)
    for name, child in list(module.named_children()):
        setattr(module, name, _to_2d(child))
    return module


def _leaves(module: nn.Module) -> list[nn.Module]:
    """The modules below `module` that are leaves for the planar rewrite (a DPAA is one leaf)."""
    if isinstance(module, DPAA) or not list(module.children()):
        return [module]
    return [leaf for child in module.children() for leaf in _leaves(child)]


def _is_planar(module: nn.Module, attention: bool) -> bool:
    """True for a block whose 2-D twin computes the same thing on [B, C, 1, L].

    With `attention`, DPAA counts as planar too, so a LIOB or a whole stage becomes one 2-D region.
    """
    blocks = _PLANAR_BLOCKS + ((DPAA, LIOB) if attention else ())
    leaf_types = _PLANAR_LEAVES + ((DPAA,) if attention else ())
    if isinstance(module, blocks + _PLANAR_LEAVES):
        return not isinstance(module, (nn.ReLU, nn.Identity))  # nothing to gain from wrapping these alone
    if type(module) is nn.Sequential and len(module):
        leaves = _leaves(module)
        return all(isinstance(m, leaf_types) for m in leaves) and any(isinstance(m, (nn.Conv1d, DPAA)) for m in leaves)
    return False


class Planar(nn.Module):
    """Runs a 2-D block on a 1-D tensor: [B, C, L] -> unsqueeze -> block2d -> squeeze -> [B, C', L']."""

    def __init__(self, block2d: nn.Module) -> None:
        super().__init__()
        self.block = block2d

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x.unsqueeze(2)).squeeze(2)


def linear_from_conv1x1(conv: nn.Conv1d) -> nn.Linear:
    """The nn.Linear that computes a kernel-1 Conv1d on the channel rows of a [N, C] matrix (same weights)."""
    linear = nn.Linear(conv.in_channels, conv.out_channels, bias=conv.bias is not None)
    with torch.no_grad():
        linear.weight.copy_(conv.weight[:, :, 0])
        if conv.bias is not None:
            linear.bias.copy_(conv.bias)
    return linear.to(conv.weight.dtype)


class StreamlinedDPAA(nn.Module):
    """DPAA on [B, C, L] with the same weights, in the ops ONNX Runtime's CPU provider runs fastest.

    In a batch-64 profile at stage 3's sizes (docs/performance.md, `benchmarks/bench_dpaa_ops.py`): a 1x1
    Conv1d on [B, C, 2] loops over the batch (55 us), a Gemm on the [2B, C] rows does not (15 us); the
    broadcast Add of [B, C, 1] and [B, 1, L] took ~220 us and the Mul of [B, C, 1] by alpha ~140 us (ORT
    walks it in spans of one element), the same sum as a K = 2 product [alpha w_c | 1] @ [1 ; beta w_t]
    ~60 us.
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


def _convert(module: nn.Module, planar: bool, attention: bool) -> nn.Module:
    if planar and _is_planar(module, attention):
        return Planar(_to_2d(module))
    if isinstance(module, DPAA):
        return StreamlinedDPAA(module)
    for name, child in list(module.named_children()):
        setattr(module, name, _convert(child, planar, attention))
    return module


def to_cpu_form(model: nn.Module, *, planar_convs: bool = True, planar_attention: bool = False,
                per_sensor_stem: bool = False) -> nn.Module:
    """The CPU graph form of a TinyIO or R-ResNet (training or deploy form); the input model is untouched.

    ``planar_convs=False`` streamlines DPAA only and keeps the 1-D convs: the source of the fp16 file,
    because ONNX Runtime's float16 2-D conv kernels round differently (measured on the demo checkpoint's
    -2000 deg/s edge case: max |dv| 0.048 m/s from the 2-D form, 0.011 m/s from the 1-D one).
    ``planar_attention=True`` (with planar convs) runs DPAA in 2-D as well, and ``per_sensor_stem=True``
    writes the conv reading the input as a `PerSensorConv`: together, the int8 file's source.
    """
    if planar_attention and not planar_convs:
        raise ValueError("planar_attention needs planar_convs")
    converted = _convert(copy.deepcopy(model).eval(), planar_convs, planar_attention)
    if per_sensor_stem:
        split_input_conv(converted, model.config.in_channels)
    return converted.eval()
