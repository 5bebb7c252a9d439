"""The int8 artifact's margins against verify's bounds, beside the issue's swap (a different model in its slot).

    python benchmarks/int8_margins.py [CKPT] --artifacts DIR [--scale 1.08] [--data DIR]

Runs verify's int8 checks on DIR's int8 file, then on a copy of DIR whose int8 file is the deploy model with its
last head Linear's weight times `--scale`, exported as fp32 ONNX, with the manifest's sha256 and size updated
(`tinyio_export.testing.swap_in_scaled_model`). Prints, for both, each int8 figure with its bound and the
ratio figure / bound (< 1 passes), and the verdict of every int8 check.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

from tinyio_export.checkpoint import load_checkpoint
from tinyio_export.console import table
from tinyio_export.testing import swap_in_scaled_model
from tinyio_export.verify import verify


def _rows(label: str, report) -> list[list[str]]:
    art = next(a for a in report.artifacts if a.name == "int8")
    tensors, traj = art.check("tensors").details, art.check("trajectories").details
    bounds, figures = tensors.get("bounds", {}), dict(tensors.get("int8_error", {}))
    figures["max_abs"] = tensors.get("real_vs_fp32", {}).get("max_abs")
    rows = []
    for key, name in (("p50_abs", "median |dv| (m/s)"), ("p90_abs", "p90 |dv| (m/s)"), ("max_abs", "max |dv| (m/s)")):
        if key in bounds and figures.get(key) is not None:
            rows.append([label, name, f"{figures[key]:.4f}", f"{bounds[key]:.4f}", f"{figures[key] / bounds[key]:.2f}"])
    change, bound = traj.get("ate_change_pct"), traj.get("bound_pct")
    if change is not None:
        rows.append([label, "|dATE| (%)", f"{abs(change):.3f}", f"{bound:g}", f"{abs(change) / bound:.2f}"])
    verdicts = ", ".join(f"{c.name} {c.status}" for c in art.checks)
    rows.append([label, "checks", verdicts, "", ""])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", help="checkpoint (default: the bundled demo checkpoint)")
    parser.add_argument("--artifacts", required=True, help="an export folder of that checkpoint")
    parser.add_argument("--scale", type=float, default=1.08)
    parser.add_argument("--data", help="verify's data (default: the bundled held-out split)")
    args = parser.parse_args()
    ckpt = load_checkpoint(args.checkpoint)
    rows = _rows("int8", verify(ckpt, args.artifacts, data=args.data, budget=False, names=["int8"]))
    with tempfile.TemporaryDirectory() as tmp:
        swapped = Path(tmp) / "swapped"
        shutil.copytree(args.artifacts, swapped)
        swap_in_scaled_model(ckpt, swapped, scale=args.scale)
        rows += _rows(f"swap x{args.scale:g}", verify(ckpt, swapped, data=args.data, budget=False, names=["int8"]))
    print(table(["file", "figure", "value", "bound", "value / bound"], rows, align="llrrr"))


if __name__ == "__main__":
    main()
