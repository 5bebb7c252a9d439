"""Time of each step of the deploy pipeline, measured in one run on this machine.

    python benchmarks/bench_pipeline.py [CKPT] [--formats ...]

Runs `tinyio_export.pipeline.deploy` into a temporary folder (default: the bundled checkpoint and data) and
prints the machine, the seconds of every step and of every export format. Not a test: figures, no asserts.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from tinyio_export.console import table
from tinyio_export.pipeline import deploy, machine_description


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", nargs="?")
    parser.add_argument("--formats", nargs="+")
    args = parser.parse_args()
    machine = machine_description()
    print(f"machine: {machine['cpu']}, {machine['cores']} cores; torch {machine['torch']}, "
          f"onnxruntime {machine['onnxruntime']}, python {machine['python']}")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        result = deploy(args.checkpoint, Path(tmp) / "artifacts", formats=args.formats)
        wall = time.perf_counter() - start
        import json

        manifest = json.loads((Path(tmp) / "artifacts" / "manifest.json").read_text())
    print()
    print(table(["step", "seconds"], [[s["name"], f"{s['seconds']:.1f}"] for s in result["steps"]]
                + [["total (in deploy)", f"{result['total_seconds']:.1f}"], ["wall, with imports", f"{wall:.1f}"]]))
    print()
    print(table(["export format", "seconds"], [[a["name"], f"{a.get('export_seconds', float('nan')):.1f}"]
                                               for a in manifest["artifacts"]]))
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
