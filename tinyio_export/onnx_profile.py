"""Params, FLOPs and memory of an exported `.onnx` / `.ort` file, in the conventions of `profile.py`.

Counted on the ONNX graph with shapes inferred at batch 1 (the torch profile's input):

* MACs: Conv (output elements x C_in/groups x kernel), Gemm and MatMul with a weight (output
  elements x the contracted length), bias excluded; a MatMul of two activations (the CPU form's DPAA
  writes its broadcast sum so) is 0, as thop counts only layers. FLOPs (thop-style) = MACs +
  BatchNormalization 4 per output element + the temporal pools: a ReduceMean/ReduceMax over the last
  axis (time) of a [B, C, L] (or planar [B, C, 1, L]) tensor, or a pool whose window spans the whole
  last axis and nothing else (the mobile graph's Average/MaxPool over (1, L)), counts (L + 1) per
  output element, as thop counts the adaptive pools the paper uses. Everything else (ReLU, MaxPool, Sigmoid,
  Add/Mul, the channel mean/max, Reshape, Q/DQ, Cast) is 0.
* Params: elements of the initializers that are the weight or bias of a Conv, ConvTranspose, Gemm,
  MatMul or BatchNormalization (scale and bias; running mean/var are buffers, as in torch), each
  initializer once (a weight shared by two nodes, like DPAA's fc1/fc2, is one parameter tensor),
  seen through DequantizeLinear / Cast / Identity (int8 and fp16 files count the same); plus one per
  use of a scalar float constant as an operand of Mul: a DPAA's softmax(fusion_logits) folds into
  its alpha and beta scalars, which constant folding may merge when equal, so they are counted per
  use (2 per DPAA = its 2 logits). Integer initializers (shapes, axes, pads) are never parameters.
  With these rules the deploy model's torch and ONNX profiles agree exactly.
* Peak memory (analytic): bytes of all initializers plus the peak of live activation bytes over
  the node order at batch 1 (Reshape/Flatten/Squeeze/Unsqueeze/Identity are views), as profile.py.
* ONNX Runtime memory (`ort_memory`): measured in a fresh subprocess: resident-set growth after
  creating the session (1 thread) and after 20 batch-1 runs, and the peak RSS (the child's own
  high-water mark, VmHWM = ru_maxrss of that process alone).

An `.ort` file cannot be parsed by the onnx package: its graph figures come from the sibling `.onnx`
of the same stem when there is one (said so in `counted_from`); inputs, outputs and metadata are
read through onnxruntime.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .budget import check_budget, load_budget, paper_notes, within_budget
from .console import footnotes, table
from .onnx_file import CHANNEL_MEAN_PREFIX, opset_of
from .util.errors import first_line
from .util.runs import ort_session

MB = float(2**20)
_VIEWS = {"Reshape", "Flatten", "Squeeze", "Unsqueeze", "Identity"}
_PASS_THROUGH = {"DequantizeLinear", "Cast", "Identity"}
_WEIGHT_INPUTS = {
    "Conv": (1, 2),
    "ConvTranspose": (1, 2),
    "Gemm": (1, 2),
    "BatchNormalization": (1, 2),
    "MatMul": (0, 1),
}
_POOLS = {"AveragePool", "MaxPool", "GlobalAveragePool", "GlobalMaxPool"}
_ELEM_BYTES = {1: 4, 2: 1, 3: 1, 4: 2, 5: 2, 6: 4, 7: 8, 9: 1, 10: 2, 11: 8, 12: 4, 13: 8, 16: 2}


class OnnxProfileError(ValueError):
    """A file that cannot be profiled (not ONNX, unreadable)."""


def _load(path: Path) -> Any:
    import onnx

    try:
        return onnx.load(str(path))
    except Exception as exc:
        raise OnnxProfileError(
            f"{path}: not a readable ONNX model ({str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__})"
        ) from None


def _at_batch(model: Any, batch: int = 1) -> Any:
    """A copy with every symbolic input dimension set to `batch`, shapes inferred (with data propagation)."""
    import onnx
    from onnx import shape_inference

    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    for value in copy.graph.input:
        for dim in value.type.tensor_type.shape.dim:
            if dim.HasField("dim_param") or not dim.HasField("dim_value"):
                dim.dim_value = batch
    for value in copy.graph.output:  # let inference fill these in
        for dim in value.type.tensor_type.shape.dim:
            if dim.HasField("dim_param"):
                dim.Clear()
    del copy.graph.value_info[:]
    return shape_inference.infer_shapes(copy, data_prop=True)


class _Graph:
    def __init__(self, model: Any) -> None:
        from onnx import numpy_helper

        self.model = model
        g = model.graph
        self.inits = {i.name: i for i in g.initializer}
        self.constants: dict[str, np.ndarray] = {}
        for node in g.node:  # Constant nodes count as initializers for shapes/axes
            if node.op_type == "Constant" and node.attribute and node.attribute[0].name == "value":
                self.constants[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
        self.producer = {o: n for n in g.node for o in n.output}
        self.shapes: dict[str, tuple[list[int], int]] = {}
        for v in (*g.input, *g.value_info, *g.output):
            t = v.type.tensor_type
            if t.HasField("shape"):
                self.shapes[v.name] = (
                    [d.dim_value if d.HasField("dim_value") else -1 for d in t.shape.dim],
                    t.elem_type,
                )
        for name, init in self.inits.items():
            self.shapes[name] = (list(init.dims), init.data_type)

    def shape(self, name: str) -> list[int] | None:
        entry = self.shapes.get(name)
        return entry[0] if entry and all(d >= 0 for d in entry[0]) else None

    def numel(self, name: str) -> int | None:
        shape = self.shape(name)
        return int(np.prod(shape)) if shape is not None else None

    def const(self, name: str) -> np.ndarray | None:
        from onnx import numpy_helper

        if name in self.inits:
            return numpy_helper.to_array(self.inits[name])
        return self.constants.get(name)

    def source_initializer(self, name: str) -> Any:
        """The initializer `name` is, or comes from through DequantizeLinear/Cast/Identity; else None."""
        seen = 0
        while name not in self.inits and seen < 8:
            node = self.producer.get(name)
            if node is None or node.op_type not in _PASS_THROUGH:
                return None
            name, seen = node.input[0], seen + 1
        return self.inits.get(name)


def _attr(node: Any, name: str, default: Any) -> Any:
    from onnx import helper

    for a in node.attribute:
        if a.name == name:
            return helper.get_attribute_value(a)
    return default


def _reduce_axes(node: Any, graph: _Graph) -> list[int] | None:
    if len(node.input) > 1 and node.input[1]:
        axes = graph.const(node.input[1])
        return None if axes is None else [int(a) for a in np.atleast_1d(axes)]
    axes = _attr(node, "axes", None)
    return None if axes is None else [int(a) for a in axes]


def _temporal_pool_flops(node: Any, graph: _Graph) -> int:
    """(L + 1) per output element for a reduction/pool over exactly the whole last (time) axis; else 0."""
    shape_in, out = graph.shape(node.input[0]), graph.numel(node.output[0])
    if shape_in is None or out is None:
        return 0
    length = shape_in[-1]
    if node.op_type in ("ReduceMean", "ReduceMax"):
        axes = _reduce_axes(node, graph)
        rank = len(shape_in)
        planar = rank == 3 or (rank == 4 and shape_in[2] == 1)  # [B, C, L] or the planar [B, C, 1, L]
        if planar and axes is not None and [a % rank for a in axes] == [rank - 1]:  # keepdims or not
            return (length + 1) * out
        return 0
    if node.op_type in _POOLS and len(shape_in) >= 3:
        spatial = shape_in[2:]
        kernel = spatial if node.op_type.startswith("Global") else list(_attr(node, "kernel_shape", []))
        if kernel and kernel[-1] == length and all(k == 1 for k in kernel[:-1]) and all(s == 1 for s in spatial[:-1]):
            return (length + 1) * out
    return 0


def count_onnx(model: Any, batch: int = 1) -> dict[str, Any]:
    """Params, thop-style FLOPs, MACs, parameter bytes and the activation peak of a ModelProto at `batch`."""
    from onnx import numpy_helper

    graph = _Graph(_at_batch(model, batch))
    flops = macs = 0
    params: dict[str, int] = {}
    scalar_uses = 0
    unknown: list[str] = []
    for node in graph.model.graph.node:
        op = node.op_type
        out = graph.numel(node.output[0]) if node.output else None
        if op in ("Conv", "MatMul") and node.name.startswith(CHANNEL_MEAN_PREFIX):
            continue  # DPAA's channel mean written as a MatMul / 1x1 Conv (export.onnx): a reduction, 0 as in torch
        if op in ("Conv", "ConvTranspose"):
            w = graph.shape(node.input[1])
            ref = out if op == "Conv" else graph.numel(node.input[0])
            if w is None or ref is None:
                unknown.append(node.name)
                continue
            m = ref * int(np.prod(w[1:]))
            macs, flops = macs + m, flops + m
        elif op == "MatMul" and all(graph.source_initializer(i) is None for i in node.input[:2]):
            pass  # a product of two activations (the CPU form's DPAA mix): elementwise in torch, 0 as in thop
        elif op in ("Gemm", "MatMul"):
            a = graph.shape(node.input[0])
            if a is None or out is None:
                unknown.append(node.name)
                continue
            k = a[0] if (op == "Gemm" and _attr(node, "transA", 0)) else a[-1]
            macs, flops = macs + out * k, flops + out * k
        elif op == "BatchNormalization" and out is not None:
            flops += 4 * out
        elif op in ("ReduceMean", "ReduceMax", *_POOLS):
            flops += _temporal_pool_flops(node, graph)
        sources = [graph.source_initializer(node.input[i]) if i < len(node.input) else None
                   for i in _WEIGHT_INPUTS.get(op, ())]
        if op == "MatMul":  # the constant operand is the weight (both constant: not a layer)
            sources = [s for s in sources if s is not None] if sum(s is not None for s in sources) == 1 else []
        if sources and sources[0] is not None:
            # A layer is keyed by its weight: a bias is counted once per weight, so a conv applied twice
            # (DPAA's fc1/fc2 on the avg and max paths) counts once even where int8 gives each use its own
            # int32 bias tensor.
            key = sources[0].name
            params[key] = _numel(sources[0])
            for extra, init in enumerate(sources[1:], 1):
                if init is not None:
                    params[f"{key}#{extra}"] = _numel(init)
        if op == "Mul":
            for name in node.input:
                init = graph.source_initializer(name)
                if init is not None and int(np.prod(init.dims) if init.dims else 1) == 1 \
                        and numpy_helper.to_array(init).dtype.kind in "fiu" and _is_float_value(graph, name):
                    scalar_uses += 1
    param_bytes = sum(len(numpy_helper.to_array(i).tobytes()) for i in graph.model.graph.initializer
                      if not i.name.startswith(CHANNEL_MEAN_PREFIX))  # a constant of the mean, not a weight
    act = _activation_peak(graph)
    return {"params": sum(params.values()) + scalar_uses, "flops": int(flops), "macs": int(macs),
            "param_bytes": int(param_bytes), "activation_peak_bytes": int(act),
            "peak_memory_mb": (param_bytes + act) / MB, "param_tensors": len(params), "scalar_params": scalar_uses,
            "nodes": len(graph.model.graph.node), "uncounted_nodes": unknown}


def _numel(init: Any) -> int:
    return int(np.prod(init.dims)) if init.dims else 1


def _is_float_value(graph: _Graph, name: str) -> bool:
    entry = graph.shapes.get(name)
    if entry is not None:
        return entry[1] in (1, 10, 11, 16)  # float, float16, double, bfloat16
    node = graph.producer.get(name)
    return node is not None and node.op_type == "DequantizeLinear"


def _activation_peak(graph: _Graph) -> int:
    """Peak live activation bytes over the node order (views share their input's storage)."""
    g = graph.model.graph
    nodes = list(g.node)
    root: dict[str, str] = {}
    size: dict[str, int] = {}
    born: dict[str, int] = {}
    last: dict[str, int] = {}

    def nbytes(name: str) -> int:
        entry = graph.shapes.get(name)
        if entry is None or any(d < 0 for d in entry[0]):
            return 0
        return int(np.prod(entry[0])) * _ELEM_BYTES.get(entry[1], 4)

    for value in g.input:
        if value.name not in graph.inits:
            root[value.name], size[value.name], born[value.name] = value.name, nbytes(value.name), 0
    constant = set(graph.inits) | set(graph.constants) | {""}
    for node in nodes:  # tensors computed from constants only (e.g. DequantizeLinear of a weight) are weights
        if all(name in constant for name in node.input):
            constant.update(node.output)
    for i, node in enumerate(nodes):
        if all(name in constant for name in node.output):
            continue
        for name in node.input:
            if name in root:
                base = root[name]
                last[base] = max(last.get(base, i), i)
        for name in node.output:
            if node.op_type in _VIEWS and node.input and node.input[0] in root:
                root[name] = root[node.input[0]]
            elif node.op_type != "Constant":
                root[name], size[name], born[name] = name, nbytes(name), i
    end = len(nodes)
    for value in g.output:
        if value.name in root:
            last[root[value.name]] = end
    peak = 0
    for step in range(end + 1):
        peak = max(peak, sum(s for n, s in size.items() if born[n] <= step <= last.get(n, born[n])))
    return peak


def _ort_info(path: Path) -> dict[str, Any]:
    session = ort_session(Path(path))
    return {
        "inputs": [{"name": i.name, "shape": list(i.shape), "type": i.type} for i in session.get_inputs()],
        "outputs": [{"name": o.name, "shape": list(o.shape), "type": o.type} for o in session.get_outputs()],
        "metadata": dict(session.get_modelmeta().custom_metadata_map or {}),
    }


def profile_file(path: str | os.PathLike) -> dict[str, Any]:
    """Graph figures of a .onnx (or .ort, via its sibling .onnx) file; pure, no session memory measurement."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file", str(path))
    suffix = path.suffix.lower()
    if suffix not in (".onnx", ".ort"):
        raise OnnxProfileError(f"{path}: expected a .onnx or .ort file")
    result: dict[str, Any] = {"path": str(path), "format": suffix[1:], "size_bytes": path.stat().st_size}
    try:
        result.update(_ort_info(path))
    except Exception as exc:
        raise OnnxProfileError(
            f"{path}: ONNX Runtime cannot load it ({first_line(exc, with_type=False, limit=200)})"
        ) from None
    if suffix == ".onnx":
        source, note = path, "the file itself"
    else:
        sibling = path.with_suffix(".onnx")
        if sibling.is_file():
            source = sibling
            note = (f"{sibling.name} (the ORT format is a flatbuffer the onnx package cannot parse; the .ort was "
                    "converted from this file, with ORT's graph optimizations applied)")
        else:
            source, note = None, "nothing: no sibling .onnx to count the graph on (the onnx package cannot parse .ort)"
    result["counted_from"] = note
    if source is not None:
        model = _load(source)

        result["opset"] = opset_of(model)
        result.update(count_onnx(model))
    else:
        result.update(params=None, flops=None, macs=None, peak_memory_mb=None)
    return result


_MEMORY_SCRIPT = r"""
import json, os, resource, sys
import numpy as np
import onnxruntime as ort

def rss():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return None

path, runs = sys.argv[1], int(sys.argv[2])
base = rss()
so = ort.SessionOptions()
so.intra_op_num_threads = 1
so.inter_op_num_threads = 1
so.log_severity_level = 3
session = ort.InferenceSession(path, sess_options=so, providers=["CPUExecutionProvider"])
after_session = rss()
inp = session.get_inputs()[0]
shape = [d if isinstance(d, int) and d > 0 else 1 for d in inp.shape]
x = np.random.default_rng(0).normal(size=shape).astype(np.float32)
for _ in range(runs):
    session.run(None, {inp.name: x})
after_runs = rss()
maxrss, source = None, "VmHWM"
try:  # this process's own high-water mark (ru_maxrss on Linux keeps the parent's peak across fork+exec)
    with open("/proc/self/status") as f:
        maxrss = next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmHWM:"))
except (OSError, StopIteration):
    maxrss, source = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "ru_maxrss"
    maxrss *= 1 if sys.platform == "darwin" else 1024
print(json.dumps({"base": base, "after_session": after_session, "after_runs": after_runs, "maxrss": maxrss,
                  "peak_source": source}))
"""


def ort_memory(path: str | os.PathLike, runs: int = 20, timeout: float = 120.0) -> dict[str, Any]:
    """Memory ONNX Runtime takes for `path`, measured in a fresh python process (MB = 2**20 bytes).

    `session_mb`: resident-set growth from after `import onnxruntime` to after creating the session;
    `after_runs_mb`: growth to after `runs` batch-1 runs (arena, kernels' scratch); `peak_rss_mb`: the
    process's peak RSS (its own high-water mark VmHWM where /proc exists, else ru_maxrss; it includes the
    python interpreter, numpy and onnxruntime themselves).
    """
    proc = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(path), str(runs)], capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        raise OnnxProfileError(f"{path}: the memory probe failed ({tail[0][:200]})")
    raw = json.loads(proc.stdout.strip().splitlines()[-1])

    def mb(value: int | None) -> float | None:
        return None if value is None else value / MB

    grow = lambda key: mb(raw[key] - raw["base"]) if raw[key] is not None and raw["base"] is not None else None  # noqa: E731
    return {"runs": runs, "threads": 1, "session_mb": grow("after_session"), "after_runs_mb": grow("after_runs"),
            "peak_rss_mb": mb(raw["maxrss"]), "baseline_rss_mb": mb(raw["base"]),
            "method": (f"fresh subprocess; RSS from /proc/self/statm before/after; peak RSS from {raw['peak_source']}"
                       + (" (VmHWM, the process's own ru_maxrss: Linux's ru_maxrss keeps the parent's peak across "
                          "fork+exec)" if raw["peak_source"] == "VmHWM" else ""))}


def onnx_profile_report(path: str | os.PathLike, *, budget_path: str | os.PathLike | None = None,
                        memory: bool = True, runs: int = 20) -> dict[str, Any]:
    """profile_file + ort_memory + the budget check (graph figures against the budget; ORT memory beside it)."""
    report = profile_file(path)
    arch = report.get("metadata", {}).get("tinyio.arch", "tinyio")
    report["arch"] = arch
    report["ort_memory"] = ort_memory(path, runs=runs) if memory else None
    if report.get("params") is None:
        report.update(budget=None, budget_file=None, within_budget=True)
        return report
    budget = load_budget(budget_path, arch=arch)
    checks = check_budget(report, budget)
    report.update(budget=checks, budget_file=str(budget.path), paper=budget.paper, within_budget=within_budget(checks))
    if report["ort_memory"] and report["ort_memory"]["after_runs_mb"] is not None:
        # beside the budget's peak memory, not judged by it: RSS counts ONNX Runtime's own arena, kernels and
        # scratch, while the budget (and the paper's figure) is weights + activations, the analytic figure
        limit = budget.limits["peak_memory_mb"]
        report["ort_memory"].update(limit_mb=limit, within_limit=report["ort_memory"]["after_runs_mb"] <= limit,
                                    judged=False)
    return report


def format_onnx_profile_report(report: dict[str, Any]) -> str:
    def fmt(metric: str, value: Any) -> str:
        if value is None:
            return "-"
        return f"{value:,.3f}" if metric == "peak_memory_mb" else f"{int(value):,}"

    rows = []
    paper = (report.get("paper") or {}).get("deploy", {})
    budget = report.get("budget") or {}
    for metric, label in (
        ("params", "params"),
        ("flops", "FLOPs (thop)"),
        ("macs", "MACs"),
        ("peak_memory_mb", "peak memory (MB, analytic)"),
    ):
        check = budget.get(metric)
        rows.append([label, fmt(metric, report.get(metric)), fmt(metric, paper.get(metric)),
                     fmt(metric, check["limit"]) if check else "-", ("ok" if check["ok"] else "OVER") if check else ""])
    lines = [f"{report.get('arch', '?')} profile of {report['path']} ({report['format']}, "
             f"{report['size_bytes'] / MB:.2f} MB on disk); counted on {report['counted_from']}",
             "batch 1; FLOPs thop-style, params as in docs/export.md (tinyio_export/onnx_profile.py)", "",
             table(["", "file", "paper (deploy)", "limit", "budget"], rows)]
    mem = report.get("ort_memory")
    if mem:
        f = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
        lines += [
            "",
            f"ONNX Runtime (fresh process, 1 thread): +{f(mem['session_mb'])} MB RSS for the session, "
            f"+{f(mem['after_runs_mb'])} MB after {mem['runs']} runs; peak RSS {f(mem['peak_rss_mb'])} MB",
            footnotes(["measured, not judged by the budget: RSS counts ONNX Runtime's own arena and kernels; the "
                       "budget's peak memory is weights + activations (the analytic row above)."]),
        ]
    if report.get("budget") is not None:
        notes = ["paper (deploy): the paper's TinyIO_deploy column; limit: what the file is held to "
                 "(models/<arch>/budget.toml)."]
        lines += ["", footnotes(notes + paper_notes(report.get("arch", "tinyio")))]
    if report.get("budget") is not None:
        lines += ["", f"{'within budget' if report['within_budget'] else 'OVER BUDGET'} (params, FLOPs and analytic "
                      f"peak memory against {report['budget_file']})"]
    return "\n".join(lines)
