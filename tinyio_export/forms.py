"""Graph forms: which torch graph an artifact is made from. The same deploy weights, arranged for a runtime.

Each form is a rewrite of the deploy model that computes the same numbers (checked at export). The manifest
records a form by its `name`; `export.cpu_form.to_cpu_form` builds the CPU forms, `export.mobile.to_mobile` the
mobile one (docs/export.md says why each exists).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GraphForm:
    """How the deploy model is rewritten before tracing.

    conv2d: conv blocks run as their 2-D twins on [B, C, 1, L] (ONNX Runtime's blocked 2-D conv kernels).
    streamlined_attention: DPAA in the ops ORT's CPU provider runs fastest (`nets.dpaa.StreamlinedDPAA`).
    planar_attention: DPAA in 2-D as well (`PlanarDPAA`), so the stages are one 2-D region (ORT's int8 kernels).
    per_sensor_stem: the conv reading the input split into a gyro and an accel conv (int8: one scale each).
    input_fold: the conv reading the input is an `export.input_fold.InputAffineConv` (the input centred and
        scaled per channel, folded into that conv's weights and bias); the caller folds with its calibration
        statistics, and a model not yet folded is folded with the contract's constants.
    mobile: everything in 2-D ops the mobile EPs list, fixed batch 1 (`export.mobile`).
    """

    name: str
    conv2d: bool = False
    streamlined_attention: bool = False
    planar_attention: bool = False
    per_sensor_stem: bool = False
    input_fold: bool = False
    mobile: bool = False

    def __str__(self) -> str:
        return self.name


PLAIN = GraphForm("plain")  # the deploy model as torch traces it
CPU = GraphForm("cpu", conv2d=True, streamlined_attention=True)  # the fp32 .onnx (and .ort)
CPU_INT8 = GraphForm("cpu-int8", conv2d=True, streamlined_attention=True, planar_attention=True,
                     per_sensor_stem=True)  # the int8 file's source
CPU_CONV1D = GraphForm("cpu-conv1d", streamlined_attention=True)  # the fp16 file's source: 1-D convs kept
CPU_INT8_FOLDED = GraphForm("cpu-int8-folded", conv2d=True, streamlined_attention=True, planar_attention=True,
                            input_fold=True)  # the int8 file's source: one centred, scaled input for every channel
CPU_CONV1D_FOLDED = GraphForm("cpu-conv1d-folded", streamlined_attention=True, input_fold=True)  # fp16's source
MOBILE = GraphForm("mobile", conv2d=True, mobile=True)  # NNAPI / Core ML EPs, ExecuTorch's XNNPACK

FORMS: dict[str, GraphForm] = {f.name: f for f in (PLAIN, CPU, CPU_INT8, CPU_CONV1D, CPU_INT8_FOLDED,
                                                    CPU_CONV1D_FOLDED, MOBILE)}
# what `export.onnx.export_onnx` writes
ONNX_FORMS = (CPU, CPU_INT8, CPU_CONV1D, CPU_INT8_FOLDED, CPU_CONV1D_FOLDED, PLAIN)


def graph_form(value: GraphForm | str) -> GraphForm:
    """A GraphForm, or the form of that name; ValueError for an unknown name."""
    if isinstance(value, GraphForm):
        return value
    try:
        return FORMS[value]
    except KeyError:
        raise ValueError(f"graph_form must be one of {', '.join(FORMS)}, not {value!r}") from None
