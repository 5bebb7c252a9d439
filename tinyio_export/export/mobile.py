"""The mobile-EP variant: the same network written with 2-D ops only, fixed batch 1, for NNAPI and CoreML.

ONNX Runtime's NNAPI EP (and XNNPACK) accept only 2-D Conv and 2-D pools, and NNAPI has no ReduceMax.
`to_mobile` rewrites a deploy model in torch, weight for weight: every Conv1d(k, s, p) becomes a
Conv2d((1, k), (1, s), (0, p)) on [B, C, 1, L] tensors, every MaxPool1d a MaxPool2d((1, k)), and DPAA's
reductions become 2-D pools every EP lists: the temporal mean/max are Average/MaxPool2d over (1, L), the
channel mean/max a Transpose plus Average/MaxPool2d over (C, 1) (NNAPI has no ReduceMax, CoreML's
NeuralNetwork format no ReduceMean or Unsqueeze). The input contract is unchanged (``imu`` [1, 6, 200];
a Reshape to [1, 6, 1, 200] is inside the graph). `mobile_usability` records what
onnxruntime.tools' usability checker says for NNAPI and CoreML, plus the caveats it does not check.
"""
from __future__ import annotations

import copy
import io
import logging
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from ..nets.dpaa import DPAA, TemporalPool
from ..nets.layers import conv2d_from_conv1d, maxpool2d_from_maxpool1d
from ..onnx_file import check_io_contract, finish_onnx
from .onnx import simplify, torch_to_onnx
from .rewrite import checked_rewrite
from .step import ExportOptions, FormatContext

_UNSUPPORTED_1D = (
    nn.BatchNorm1d,
    nn.AvgPool1d,
    nn.AdaptiveAvgPool1d,
    nn.AdaptiveMaxPool1d,
    nn.ConvTranspose1d,
    TemporalPool,
)


def _convert(module: nn.Module) -> nn.Module:
    if isinstance(module, DPAA):
        return module.form(planar=True, for_mobile=True)
    if isinstance(module, nn.Conv1d):
        return conv2d_from_conv1d(module)
    if isinstance(module, nn.MaxPool1d):
        return maxpool2d_from_maxpool1d(module)
    if isinstance(module, _UNSUPPORTED_1D):
        raise ValueError(f"the mobile rewrite does not handle {type(module).__name__} (export the deploy form)")
    for name, child in list(module.named_children()):
        setattr(module, name, _convert(child))
    return module


class MobileWrapper(nn.Module):
    """imu [B, C, L] -> Reshape to [B, C, 1, L] -> the 2-D network -> velocity [B, 2]."""

    def __init__(self, net2d: nn.Module) -> None:
        super().__init__()
        self.net = net2d
        self.config = getattr(net2d, "config", None)

    def forward(self, imu: torch.Tensor) -> torch.Tensor:
        batch, channels, length = imu.shape
        return self.net(imu.reshape(batch, channels, 1, length))  # a Reshape: CoreML NeuralNetwork has no Unsqueeze


def to_mobile(deploy: nn.Module) -> MobileWrapper:
    """A 2-D copy of a deploy-form TinyIO or R-ResNet (the input model is untouched)."""
    return MobileWrapper(_convert(copy.deepcopy(deploy).eval())).eval()


# ------------------------------------------------------------------------------------ usability check
_RANK_CAVEATS = {  # op -> spatial rank an EP needs (the checker lists these caveats but does not check them)
    "Conv": 2, "MaxPool": 2, "AveragePool": 2, "GlobalAveragePool": 2, "GlobalMaxPool": 2,
}


def _spatial_rank_violations(model: Any) -> list[str]:
    """Conv/pool nodes whose input is not 4-D (NNAPI: "Only 2D Conv/Pool is supported")."""
    from onnx import shape_inference

    inferred = shape_inference.infer_shapes(model)
    ranks = {v.name: len(v.type.tensor_type.shape.dim) for v in
             (*inferred.graph.input, *inferred.graph.value_info, *inferred.graph.output)}
    out = []
    for node in inferred.graph.node:
        need = _RANK_CAVEATS.get(node.op_type)
        rank = ranks.get(node.input[0]) if node.input else None
        if need is not None and rank is not None and rank != need + 2:
            out.append(f"{node.op_type}:{node.name} (input rank {rank})")
    return out


def _partition_summary(info: Any) -> dict[str, Any]:
    return {
        "verdict": info.suitability().name,
        "nodes": info.num_nodes,
        "supported_nodes": info.num_supported_nodes,
        "partitions": info.num_partitions,
        "partition_sizes": [len(g) for g in info.supported_groups],
        "unsupported_ops": sorted(info.unsupported_ops),
        "unsupported_due_to_dynamic_shape": info.nodes_unsupported_due_to_dynamic_input,
        "unsupported_due_to_rank": info.num_unsupported_nodes_due_to_rank,
        "unchecked_caveats": info.supported_ops_checker.get_caveats(),
    }


def mobile_usability(path: Path) -> dict[str, Any]:
    """What onnxruntime.tools.check_onnx_model_mobile_usability says about `path`, as a dict.

    Runs the checker's own steps through its python API (BASIC-level optimization as the .ort
    conversion does, shape inference, the per-EP partitioning with fixed shapes required) and keeps
    its log. Adds the one caveat the checker prints but does not check: Conv/pool nodes must be 2-D.
    """
    import onnx
    from onnxruntime.tools.mobile_helpers import usability_checker as uc
    from onnxruntime.tools.onnx_model_utils import ModelProtoWithShapeInfo, optimize_model

    log = io.StringIO()
    logger = logging.getLogger("tinyio_export.mobile_usability")
    logger.propagate = False
    logger.setLevel(logging.INFO)
    handler = logging.StreamHandler(log)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(handler)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            optimized = Path(tmp) / "model.onnx"
            optimize_model(Path(path), optimized, use_external_initializers=False)
            shaped = ModelProtoWithShapeInfo(optimized).model_with_shape_info
            analyses = {
                "nnapi": uc.check_nnapi_partitions(shaped, True),
                "coreml_mlprogram": uc.check_coreml_partitions(shaped, True, "coreml_supported_mlprogram_ops.md"),
                "coreml_neuralnetwork": uc.check_coreml_partitions(
                    shaped, True, "coreml_supported_neuralnetwork_ops.md"
                ),
            }
            for name, info in analyses.items():
                info.print_analysis(logger, name)
            rank_violations = _spatial_rank_violations(onnx.load(str(optimized)))
    finally:
        logger.removeHandler(handler)
    result: dict[str, Any] = {"tool": "onnxruntime.tools.check_onnx_model_mobile_usability (python API)"}
    for name, info in analyses.items():
        summary = _partition_summary(info)
        if name == "nnapi" and rank_violations:  # NNAPI: "Only 2D Conv/Pool is supported"
            summary["not_2d"] = rank_violations
        if name == "nnapi":
            summary["deprecated"] = NNAPI_DEPRECATION
        summary["all_nodes_supported"] = (summary["supported_nodes"] == summary["nodes"] and summary["partitions"] == 1
                                          and not summary.get("not_2d"))
        result[name] = summary
    result["log"] = [line for line in log.getvalue().splitlines() if line.strip()]
    return result


NNAPI_DEPRECATION = ("Android's NNAPI is deprecated since Android 15; Google's migration guide points apps to "
                     "LiteRT (the litert formats)")


def ep_verdicts(usability: Mapping[str, Any]) -> str:
    """The EPs' verdicts in one line, NNAPI's deprecation said beside its own."""
    return ", ".join(f"{ep} {usability[ep]['verdict']}" + (" (deprecated since Android 15)" if ep == "nnapi" else "")
                     for ep in ("nnapi", "coreml_mlprogram", "coreml_neuralnetwork"))


def export_mobile(deploy: nn.Module, path: Path, metadata: Mapping[str, str], probe: np.ndarray,
                  workdir: Path) -> dict[str, Any]:
    """Write the fixed-batch-1, 2-D-only ONNX file; returns its manifest report (incl. the usability verdicts)."""
    config = deploy.config
    mobile = to_mobile(deploy)
    example = torch.from_numpy(np.ascontiguousarray(probe[:1], dtype=np.float32))
    rewrite_diff = checked_rewrite(deploy, mobile, probe[:1], "2-D rewrite", atol=1e-4)
    warnings_out: list[str] = []
    raw = torch_to_onnx(mobile, example, workdir / "mobile_raw.onnx", dynamic_batch=False, warnings_out=warnings_out)
    simplified, simp = simplify(raw, probe, fixed_batch=1)
    check_io_contract(simplified, config.window, 1, config.in_channels, config.out_dim)
    info = finish_onnx(simplified, path, metadata)
    usability = mobile_usability(path)
    ops = sorted({n.op_type for n in simplified.graph.node})
    return {**info, "rewrite_max_abs_diff": rewrite_diff, "simplify": simp, "warnings": warnings_out, "ops": ops,
            "mobile_usability": usability}


def write_mobile(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `mobile` format: the 2-D, batch-1 graph for the mobile EPs, with what their checker says."""
    report = export_mobile(ctx.deploy, ctx.path("mobile"), ctx.meta["fp32"], ctx.ref_x[:8], ctx.work)
    check, tol = ctx.fixed_check("mobile")
    usability = report.pop("mobile_usability")
    return {"check": check, "tolerance": tol, "opset": report.pop("opset"), "mobile_usability": usability,
            "mobile_export": report, "_detail": ep_verdicts(usability)}
