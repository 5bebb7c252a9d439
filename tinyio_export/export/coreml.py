"""Core ML packages (`.mlpackage`, ML Program): optional, needs the `coremltools` package (the `coreml` extra).

`tinyio.mlpackage` computes in float32, `tinyio.fp16.mlpackage` in float16 (Core ML's default for ML Programs,
what the Neural Engine runs); both take `imu` float32 [1, 6, 200] and return `velocity` float32 [1, 2]. When
coremltools cannot be imported the formats are skipped with `ToolMissing` (listed in the manifest's `skipped`).

coremltools converts on any OS but predicts only on macOS. So the export's own check is, everywhere: the package
loads (its spec, not compiled), its I/O contract, its ML Program's op types, and the const tensors of its conv and
linear ops against the deploy model's weights (bit-for-bit in fp32, the float16 rounding of them in fp16); on
macOS it also runs the package on the reference inputs (`MLModel.predict`) against the checkpoint's model. Off
macOS the entry says the prediction was not run (`export_check.prediction`), never that it passed.
"""
from __future__ import annotations

import contextlib
import time
import warnings
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import torch
from torch import nn

from .. import console
from ..onnx_file import INPUT_NAME, OUTPUT_NAME
from ..util.errors import ToolMissing
from ..util.files import atomic_write_dir
from ..util.mlpackage import (
    WEIGHT_PREFIX,
    can_predict,
    compare_weights,
    contract_problems,
    quiet_coremltools,
    read_package,
    reference_weights,
)
from ..util.mlpackage import weight_problems as describe_weight_problems
from ..verify_rules import FIXED
from .errors import CheckFailed
from .mobile import to_mobile
from .rewrite import checked_rewrite
from .step import ExportOptions, FormatContext

DEPLOYMENT_TARGET = "iOS15"  # the first with ML Programs (macOS 12); what coremltools 9.0 targets by default
# The op types the 2-D graph converts to (coremltools 9.0). Another op means the converter took another path for
# some layer: the check fails so that someone looks before the package ships.
EXPECTED_OPS = frozenset({"add", "avg_pool", "cast", "concat", "conv", "linear", "max_pool", "mul", "relu",
                          "reshape", "sigmoid", "transpose"})


def coreml_version() -> str:
    """The installed coremltools version; raises ToolMissing when it cannot be imported."""
    try:
        # off macOS its import logs that the prediction binding is missing; torch's own logger (which keeps the
        # stderr it started with) warns about torchao's enums: captured at the file-descriptor level
        with console.captured("importing coremltools"), quiet_coremltools():
            import coremltools
    except Exception as exc:  # ImportError, or a broken install
        detail = str(exc).splitlines()[0] if str(exc) else ""
        raise ToolMissing(
            f"coremltools is not installed ({type(exc).__name__}: {detail}); install it with "
            '`pip install -c constraints.txt -e ".[coreml]"` to write the .mlpackage files'
        ) from None
    return str(getattr(coremltools, "__version__", "unknown"))


class FixedShapeWrapper(nn.Module):
    """imu [1, C, L] -> the 2-D network on [1, C, 1, L] -> velocity [1, out_dim], with the shape as constants.

    `mobile.MobileWrapper` reshapes by `imu.shape`, which the trace records as `aten::size` + `aten::Int`;
    coremltools 9.0 turns those into a Python int of a 1-element array, which numpy 2.4 refuses ("only
    0-dimensional arrays can be converted to Python scalars"). The package has a fixed shape anyway.
    """

    def __init__(self, net2d: nn.Module, channels: int, window: int) -> None:
        super().__init__()
        setattr(self, WEIGHT_PREFIX, net2d)  # its consts are named net_<module path> (util.mlpackage)
        self.channels, self.window = int(channels), int(window)

    def forward(self, imu: torch.Tensor) -> torch.Tensor:
        return getattr(self, WEIGHT_PREFIX)(imu.reshape(1, self.channels, 1, self.window))


def coreml_graph(deploy: nn.Module) -> FixedShapeWrapper:
    """The graph the packages are converted from: the mobile 2-D form (`mobile.to_mobile`) at batch 1.

    Why that form: Core ML runs on rank-4 NCHW tensors (the Neural Engine's layout; a 1-D conv is expanded to
    2-D on the way anyway), the 2-D form is the one already checked for ONNX Runtime's Core ML EP, and it has
    DPAA's fusion softmax precomputed (two constants) and its reductions as pools, which convert to plain
    `avg_pool`/`max_pool` ops. Weight for weight the deploy model's, so `compare_weights` can check them.
    """
    config = deploy.config
    mobile = to_mobile(deploy)
    return FixedShapeWrapper(mobile.net, config.in_channels, config.window).eval()


def _metadata(model: Any, meta: Mapping[str, str], precision: str) -> None:
    model.author = "tinyio-export"
    model.version = meta.get("tinyio.version", "")
    model.short_description = (f"TinyIO inertial odometry ({meta.get('tinyio.arch', '?')}, {precision} compute): "
                               "1 s of gyro + accel at 200 Hz in the gravity-aligned frame -> horizontal velocity")
    model.user_defined_metadata.update({k: str(v) for k, v in meta.items()})
    model.input_description[INPUT_NAME] = ("float32 [1, 6, 200]: gyro x/y/z (rad/s), accel x/y/z (m/s^2, gravity "
                                           "included), gravity-aligned game-rotation-vector frame")
    model.output_description[OUTPUT_NAME] = "float32 [1, 2]: mean horizontal velocity over the window (m/s)"


@contextlib.contextmanager
def _random_state_kept() -> Iterator[None]:
    """Put torch's and numpy's global random state back afterwards: new layers' init and the converter draw from
    them, which would change whatever the caller draws next (the weights of a model built after an export)."""
    state = np.random.get_state()
    try:
        with torch.random.fork_rng(devices=[]):
            yield
    finally:
        np.random.set_state(state)


def export_coreml(deploy: nn.Module, path: Path, metadata: Mapping[str, str], probe: np.ndarray,
                  precision: str) -> dict[str, Any]:  # pragma: no cover - needs coremltools
    """Trace the 2-D graph at batch 1, convert it to an ML Program (`precision` fp32 or fp16 compute), set the
    metadata, and save the package atomically; returns the conversion report. torch's and numpy's global random
    state are as before (building the 2-D layers and the converter draw from them)."""
    with _random_state_kept():
        return _export_coreml(deploy, path, metadata, probe, precision)


def _export_coreml(deploy: nn.Module, path: Path, metadata: Mapping[str, str], probe: np.ndarray,
                   precision: str) -> dict[str, Any]:  # pragma: no cover - needs coremltools
    version = coreml_version()  # imports it quietly
    import coremltools as ct

    graph = coreml_graph(deploy)
    example = torch.from_numpy(np.ascontiguousarray(probe[:1], dtype=np.float32))
    rewrite_diff = checked_rewrite(deploy, graph, probe[:1], "2-D rewrite", atol=1e-4)
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, quiet_coremltools() as log:
        warnings.simplefilter("always")
        traced = torch.jit.trace(graph, example)
        model = ct.convert(
            traced, source="pytorch", convert_to="mlprogram",
            inputs=[ct.TensorType(name=INPUT_NAME, shape=tuple(example.shape), dtype=np.float32)],
            outputs=[ct.TensorType(name=OUTPUT_NAME, dtype=np.float32)],
            compute_precision=ct.precision.FLOAT16 if precision == "fp16" else ct.precision.FLOAT32,
            minimum_deployment_target=getattr(ct.target, DEPLOYMENT_TARGET), skip_model_load=True,
        )
    seconds = time.perf_counter() - start
    _metadata(model, metadata, precision)
    atomic_write_dir(path, lambda tmp: model.save(str(tmp)))
    notes = sorted({f"{w.category.__name__}: {str(w.message).splitlines()[0][:200]}" for w in caught})
    return {"exporter": f"coremltools {version}", "convert_to": "mlprogram", "compute_precision": precision,
            "minimum_deployment_target": DEPLOYMENT_TARGET, "convert_seconds": round(seconds, 2),
            "converted_from": "2-D graph form (export.mobile.to_mobile), traced at batch 1",
            "rewrite_max_abs_diff": rewrite_diff, "warnings": notes, "log": log}


def static_check(path: Path, deploy: nn.Module, precision: str, meta: Mapping[str, str]) -> dict[str, Any]:
    """What any OS can check of a written package: it loads, its contract, its ops, its metadata, its weights."""
    facts = read_package(path)
    config = deploy.config
    problems = contract_problems(facts, input_name=INPUT_NAME, output_name=OUTPUT_NAME, channels=config.in_channels,
                                 window=config.window, out_dim=config.out_dim)
    extra_ops = sorted(set(facts["ops"]) - EXPECTED_OPS)
    if extra_ops:
        problems.append(f"ops beyond the 2-D graph's: {', '.join(extra_ops)}")
    written = facts["metadata"]["user_defined"]
    wrong_meta = sorted(k for k, v in meta.items() if written.get(k) != v)
    if wrong_meta:
        problems.append(f"metadata differs: {', '.join(wrong_meta)}")
    weights = compare_weights(facts["weights"], reference_weights(deploy), precision)
    problems += describe_weight_problems(weights)
    return {"loads": True, "contract": {"inputs": facts["inputs"], "outputs": facts["outputs"]},
            "model_type": facts["model_type"], "specification_version": facts["specification_version"],
            "ops": facts["ops"], "weight_ops": facts["weight_ops"],
            "weights": {k: v for k, v in weights.items() if k not in ("differ", "missing", "unknown")}
            | {k: weights[k][:5] for k in ("differ", "missing", "unknown")}, "problems": problems}


def _write(ctx: FormatContext, name: str, precision: str) -> dict:
    """Convert, check what can be checked here, and (on macOS) run the package on the reference inputs."""
    version = coreml_version()  # ToolMissing -> skipped
    path = ctx.path(name)
    report = export_coreml(ctx.deploy, path, ctx.meta[precision], ctx.ref_x, precision)
    static = static_check(path, ctx.deploy, precision, ctx.meta[precision])
    if static["problems"]:
        raise CheckFailed(f"{name}: " + "; ".join(static["problems"]), export_check={"static": static})
    weights = static["weights"]
    detail = (f"{sum(static['ops'].values())} ops ({len(static['ops'])} types), {weights['compared']} weight "
              f"tensors as the deploy model's (max |dw| {weights['max_abs_diff']:.2g})")
    why_not = can_predict()
    if why_not is None:  # pragma: no cover - macOS
        check, tol = ctx.fixed_check(name)
        check.update(static=static, prediction={"status": "passed", "runtime": "MLModel.predict, CPU_ONLY"})
        detail += f", max diff {check['max_abs_diff']:.2g}"
    else:
        tol = {"max_abs": FIXED[precision]["max_abs"]}
        check = {"passed": True, "static": static,
                 "prediction": {"status": "skipped", "reason": f"not run here: {why_not}"}}
        detail += f"; prediction not run here: {why_not}"
    return {"check": check, "tolerance": tol, "runtime_version": version, "coreml_export": report,
            "_detail": detail}


def write_coreml(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `coreml` format: the 2-D graph as an ML Program with float32 compute (skipped when not installed)."""
    return _write(ctx, "coreml", "fp32")


def write_coreml_fp16(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `coreml-fp16` format: the same ML Program with float16 compute, float32 input and output."""
    return _write(ctx, "coreml-fp16", "fp16")
