"""The CPU graph form of the plain ONNX file: the same network, arranged for ONNX Runtime's fast CPU kernels.

Two facts about ONNX Runtime's CPU provider shape it (measured: docs/performance.md):

* 2-D convolutions run through its blocked-layout (NCHWc) kernels, 1-D ones through im2col + GEMM: the
  same conv is faster as a Conv2d with a (1, k) kernel on a [B, C, 1, L] tensor.
* A broadcast multiply of a [B, C, L] tensor by a [B, C, 1] or [B, 1, L] one costs several times a
  same-shape one (a loop over C spans of L elements), and most of DPAA's time is such broadcasts.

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

The int8 file's source (`forms.CPU_INT8`) goes two steps further, for ONNX Runtime's int8 kernels:

* `planar_attention` runs DPAA on [B, C, 1, L] too (`PlanarDPAA`), so that all the stages are one 2-D
  region: ORT runs quantized convs in NHWC, and each 1-D DPAA between them costs a pair of layout Transposes;
* `per_sensor_stem` writes the stem conv as a gyro conv plus an accel conv (`PerSensorConv`), so int8 gives
  each sensor its own input scale and the stem can be quantized (a float stem leaves its max pool on ORT's
  slow uint8 NCHW pooling path).

docs/performance.md has the measurements: the int8 file from this form is faster and closer to fp32 in ATE;
the fp32 file keeps DPAA in 1-D (its planar form was slower in fp32) and one stem conv.
"""
from __future__ import annotations

import copy

from torch import nn

from ..forms import CPU, GraphForm
from ..nets.dpaa import DPAA
from ..nets.layers import (
    Planar,
    batchnorm2d_from_batchnorm1d,
    conv2d_from_conv1d,
    maxpool2d_from_maxpool1d,
    split_input_conv,
)
from ..nets.tinyio import LIOB
from .input_fold import InputAffineConv, fold_input_affine, input_statistics

# Leaves whose 2-D twin runs on [B, C, 1, L]; a block says so itself with PLANAR = True (RepBlock, BasicBlock1D).
_PLANAR_LEAVES = (nn.Conv1d, nn.BatchNorm1d, nn.MaxPool1d, nn.ReLU, nn.Identity)


def _to_2d(module: nn.Module) -> nn.Module:
    if isinstance(module, DPAA):
        return module.form(planar=True)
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
    blocks = (DPAA, LIOB) if attention else ()
    leaf_types = _PLANAR_LEAVES + ((DPAA,) if attention else ())
    if getattr(module, "PLANAR", False) or isinstance(module, blocks + _PLANAR_LEAVES):
        return not isinstance(module, (nn.ReLU, nn.Identity))  # nothing to gain from wrapping these alone
    if type(module) is nn.Sequential and len(module):
        leaves = _leaves(module)
        return all(isinstance(m, leaf_types) for m in leaves) and any(isinstance(m, (nn.Conv1d, DPAA)) for m in leaves)
    return False


def _convert(module: nn.Module, planar: bool, attention: bool) -> nn.Module:
    if planar and _is_planar(module, attention):
        return Planar(_to_2d(module))
    if isinstance(module, DPAA):
        return module.form(planar=False)
    for name, child in list(module.named_children()):
        setattr(module, name, _convert(child, planar, attention))
    return module


def to_cpu_form(model: nn.Module, form: GraphForm = CPU) -> nn.Module:
    """`model` (a TinyIO or R-ResNet, training or deploy form) in a CPU graph form; the input model is untouched.

    `forms.CPU` (conv blocks in 2-D, DPAA streamlined) is the fp32 file's; `forms.CPU_CONV1D` streamlines DPAA only
    and keeps the 1-D convs: the source of the fp16 file, because ONNX Runtime's float16 2-D conv kernels round
    differently (docs/export.md); `forms.CPU_INT8` runs DPAA in 2-D as well and writes the conv reading the input
    as a `PerSensorConv`: the int8 file's source. A form with `input_fold` (`forms.CPU_INT8_FOLDED`,
    `forms.CPU_CONV1D_FOLDED`) reads the input through an `export.input_fold.InputAffineConv`: the caller folds
    the model with its calibration statistics, else the contract's constants are used.
    """
    if form.planar_attention and not form.conv2d:
        raise ValueError("planar attention needs 2-D convs")
    if form.input_fold and not any(isinstance(m, InputAffineConv) for m in model.modules()):
        model = fold_input_affine(model, *input_statistics(None, model.config.in_channels))
    converted = _convert(copy.deepcopy(model).eval(), form.conv2d, form.planar_attention)
    if form.per_sensor_stem:
        split_input_conv(converted, model.config.in_channels)
    return converted.eval()
