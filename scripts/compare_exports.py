"""Compare two export folders file by file: ONNX graphs node for node (op, inputs, outputs, attributes) and weight
for weight (initializer bytes); TorchScript by its tensors and its inlined graph (the Python module paths and source
lines it records aside) and its outputs; lite and .ort files (whose bytes differ between two conversions of the same
model) by their outputs on the reference inputs, bit for bit; every other file by its bytes.

    python scripts/compare_exports.py OLD_DIR NEW_DIR

Made to show that a refactor changed no exported file. Exit 0 when every file pair is identical (timings and
version stamps in the manifest aside), 1 otherwise; each difference is printed.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import onnx
from onnx import numpy_helper

# manifest fields that record when and how fast, not what
VOLATILE = {"created_utc", "export_seconds", "seconds", "latency", "latency_ms", "mean_ms", "median_ms",
            "speedup_vs_fp32"}
# hashes of the files whose bytes are not reproducible (compared by their outputs instead)
UNSTABLE_HASHES = {"ort", "torchscript", "lite"}


def onnx_differences(a: Path, b: Path) -> list[str]:
    """Node-for-node and weight-for-weight differences of two ONNX files (metadata and doc strings aside)."""
    ga, gb = onnx.load(str(a)).graph, onnx.load(str(b)).graph
    out = []
    if len(ga.node) != len(gb.node):
        out.append(f"{len(ga.node)} vs {len(gb.node)} nodes")
    for i, (na, nb) in enumerate(zip(ga.node, gb.node)):
        if (na.op_type, list(na.input), list(na.output)) != (nb.op_type, list(nb.input), list(nb.output)):
            out.append(f"node {i}: {na.op_type} {list(na.input)} vs {nb.op_type} {list(nb.input)}")
        elif [x.SerializeToString() for x in na.attribute] != [x.SerializeToString() for x in nb.attribute]:
            out.append(f"node {i} ({na.op_type}): attributes differ")
    wa = {t.name: numpy_helper.to_array(t).tobytes() for t in ga.initializer}
    wb = {t.name: numpy_helper.to_array(t).tobytes() for t in gb.initializer}
    if set(wa) != set(wb):
        out.append(f"initializers differ in names: {sorted(set(wa) ^ set(wb))[:5]}")
    out += [f"initializer {k} differs" for k in sorted(set(wa) & set(wb)) if wa[k] != wb[k]]
    for label, xa, xb in (("inputs", ga.input, gb.input), ("outputs", ga.output, gb.output)):
        if [x.SerializeToString() for x in xa] != [x.SerializeToString() for x in xb]:
            out.append(f"graph {label} differ")
    return out


def _reference_inputs(directory: Path):
    import numpy as np

    with np.load(directory / "reference_inputs.npz") as data:
        return data["inputs"]


def torch_differences(a: Path, b: Path) -> list[str]:
    """TorchScript / lite: tensors and inlined graph (module paths, mangling and source lines aside), and outputs."""
    import re

    import numpy as np
    import torch
    from torch.jit.mobile import _load_for_lite_interpreter

    x = torch.from_numpy(_reference_inputs(a.parent))
    load = _load_for_lite_interpreter if a.suffix == ".ptl" else torch.jit.load
    ma, mb = load(str(a)), load(str(b))
    out = []
    if a.suffix == ".pt":
        sa, sb = ma.state_dict(), mb.state_dict()
        if sa.keys() != sb.keys() or any(not torch.equal(sa[k], sb[k]) for k in sa):
            out.append("tensors differ")

        def norm(graph: object) -> list[str]:
            text = re.sub(r"___torch_mangle_\d+|__torch__\.[\w.]+", "", str(graph))
            return [line.split(" # ")[0] for line in text.splitlines()]
        if norm(ma.inlined_graph) != norm(mb.inlined_graph):
            out.append("inlined graphs differ")
    with torch.no_grad():
        ya, yb = ma(x).numpy(), mb(x).numpy()
    if not np.array_equal(ya, yb):
        out.append(f"outputs differ (max {float(np.abs(ya - yb).max()):.3g})")
    return out


def ort_differences(a: Path, b: Path) -> list[str]:
    """.ort files: outputs on the reference inputs, bit for bit."""
    import numpy as np
    import onnxruntime

    x = _reference_inputs(a.parent)
    ya, yb = (onnxruntime.InferenceSession(str(p), providers=["CPUExecutionProvider"]).run(None, {"imu": x})[0]
              for p in (a, b))
    return [] if np.array_equal(ya, yb) else [f"outputs differ (max {float(np.abs(ya - yb).max()):.3g})"]


def strip(obj):
    if isinstance(obj, dict):
        drop = VOLATILE | ({"sha256", "size_bytes"} if obj.get("name") in UNSTABLE_HASHES else set())
        return {k: strip(v) for k, v in obj.items() if k not in drop}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def manifest_differences(a: Path, b: Path) -> list[str]:
    ja, jb = strip(json.loads(a.read_text())), strip(json.loads(b.read_text()))
    out: list[str] = []
    rounding: list[str] = []

    def walk(x, y, where):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if k not in x or k not in y:
                    out.append(f"{where}.{k}: only in {'new' if k not in x else 'old'}")
                else:
                    walk(x[k], y[k], f"{where}.{k}")
        elif isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
            for i, (u, v) in enumerate(zip(x, y)):
                walk(u, v, f"{where}[{i}]")
        elif x == y:
            return
        elif isinstance(x, float) and isinstance(y, float) and abs(x - y) <= 1e-12 * max(abs(x), abs(y)):
            rounding.append(where)  # the same number computed in another order (last bits)
        elif x != y:
            out.append(f"{where}: {str(x)[:80]} vs {str(y)[:80]}")
    walk(ja, jb, "manifest")
    if rounding:
        print(f"    ({len(rounding)} number(s) equal to 1e-12 relative, not bit for bit: {', '.join(rounding[:3])})")
    return out


def main(old: str, new: str) -> int:
    a, b = Path(old), Path(new)
    names = sorted({p.name for p in a.iterdir() if p.is_file()} | {p.name for p in b.iterdir() if p.is_file()})
    failed = False
    for name in names:
        pa, pb = a / name, b / name
        if not pa.exists() or not pb.exists():
            print(f"{name}: only in {'new' if not pa.exists() else 'old'}")
            failed = True
            continue
        if name.endswith(".onnx"):
            diffs = onnx_differences(pa, pb)
        elif name.endswith((".pt", ".ptl")):
            diffs = torch_differences(pa, pb)
        elif name.endswith(".ort"):
            diffs = ort_differences(pa, pb)
        elif name == "manifest.json":
            diffs = manifest_differences(pa, pb)
        else:
            diffs = [] if pa.read_bytes() == pb.read_bytes() else ["bytes differ"]
        print(f"{name}: {'identical' if not diffs else f'{len(diffs)} difference(s)'}")
        for d in diffs[:12]:
            print(f"    {d}")
        failed |= bool(diffs)
    return 1 if failed else 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1], sys.argv[2]))
