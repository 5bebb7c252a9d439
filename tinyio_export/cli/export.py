"""`tinyio-export export`: every phone format of a checkpoint, checked, with manifest.json."""

from __future__ import annotations

import argparse
import json
import sys

from ..checkpoint import load_checkpoint
from ..console import table
from ..export import ExportInputError, exit_code, export_artifacts, export_inputs
from ..export.formats import FORMATS
from ..export.mobile import NNAPI_DEPRECATION
from ..util.errors import EXIT_UNUSABLE
from ..writes import refuse_overlaps
from .args import add_window_argument, int_at_least

NAME = "export"
HELP = "export a checkpoint to ONNX, ORT, TorchScript, lite, mobile-EP, int8, fp16, ExecuTorch, LiteRT, Core ML"
DESCRIPTION = (
    "Export the deploy (fused, BatchNorm-free) form of a checkpoint to every phone format into "
    "--out, check each file against the training-form model, and write manifest.json. "
    "Exit 0 all written, 1 a check failed, 2 unusable input or a missing tool for a requested format."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `export`."""
    p.add_argument("checkpoint", nargs="?", help="checkpoint (.pt/.pth); default: the bundled demo checkpoint")
    p.add_argument("--out", required=True, help="output folder (refused if not empty, unless --force)")
    p.add_argument(
        "--formats",
        nargs="+",
        metavar="FORMAT",
        help=f"formats to write, names or a comma list: {', '.join(FORMATS)}, all (default: all; "
        "executorch is skipped when the package is not installed)",
    )
    p.add_argument(
        "--calib",
        metavar="DATA",
        help="RoNIN-layout sequences for int8 calibration (default: the bundled synthetic calibration split)",
    )
    p.add_argument(
        "--heldout",
        metavar="DATA",
        help="RoNIN-layout sequences for int8's ATE criterion (default: the bundled synthetic held-out split)",
    )
    p.add_argument(
        "--latency-runs", type=int_at_least(1), default=300, help="runs per model when timing int8 (default 300)"
    )
    p.add_argument("--force", action="store_true", help="replace a non-empty --out (swapped in at the end)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")
    add_window_argument(p)


def summary(manifest: dict) -> str:
    """The export as a table, then its failures, skips and the mobile / int8 verdicts."""
    rows = []
    for a in manifest["artifacts"]:
        check = a["export_check"]
        ran = "max_abs_diff" in check  # a Core ML package off macOS: checked statically, not run
        rows.append([a["name"], a["path"], a["precision"], a["batch"], f"{a['size_bytes'] / 2**20:.2f}",
                     f"{check['max_abs_diff']:.2e}" if ran else "not run", f"{a['tolerance']['max_abs']:g}",
                     "ok" if ran else "ok (not run: see below)"])
    for f in manifest["failed"]:
        rows.append([f["name"], "-", "", "", "", "", "", f"FAILED ({f.get('kind', 'error')})"])
    for s in manifest["skipped"]:
        rows.append([s["name"], "-", "", "", "", "", "", "skipped"])
    lines = [table(["format", "file", "precision", "batch", "MB", "max diff", "tolerance", "status"], rows)]
    for f in manifest["failed"]:
        lines.append(f"{f['name']}: {f['error']}")
    for s in manifest["skipped"]:
        lines.append(f"{s['name']} skipped: {s['reason']}")
    for a in manifest["artifacts"]:
        prediction = a["export_check"].get("prediction") or {}
        if prediction.get("status") == "skipped":
            lines.append(f"{a['name']}: contract, ops and weights checked; prediction {prediction['reason']}")
    kit = manifest.get("conformance") or {}
    if kit.get("written"):
        lines.append(
            f"conformance kit: {kit['path']}/ ({', '.join(kit['precisions'])}; {kit['windows']} golden "
            f"windows, {kit['trajectory_rows']['fp32']}-row stream trajectory; docs/streaming-contract.md)"
        )
    elif kit:
        lines.append(f"conformance kit not written: {kit['reason']}")
    mobile = next((a for a in manifest["artifacts"] if a["name"] == "mobile"), None)
    if mobile:
        u = mobile["mobile_usability"]
        lines.append(
            "mobile EPs: "
            + ", ".join(
                f"{ep} {u[ep]['verdict']} ({u[ep]['supported_nodes']}/{u[ep]['nodes']} nodes, "
                f"{u[ep]['partitions']} partition(s))"
                for ep in ("nnapi", "coreml_mlprogram", "coreml_neuralnetwork")
            )
        )
        lines.append(f"  NNAPI: {u['nnapi'].get('deprecated', NNAPI_DEPRECATION)}")
    int8 = next((a for a in manifest["artifacts"] if a["name"] == "int8"), None)
    if int8:
        q = int8["quantization"]
        lat = ", ".join(f"{k} {v:.2f} ms" for k, v in q["latency_ms"].items())
        lines.append(
            f"int8: {q['activation_type']} activations, {q['calibration_method']} calibration, "
            f"ATE {q['ate_change_pct']:+.2f} % ({len(q['excluded_nodes'])} node(s) in float); latency {lat}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Export every requested format into --out and print the summary; exit as `export.exit_code`."""
    refuse_overlaps({"--out": args.out}, export_inputs(args.checkpoint, args.calib, args.heldout))
    checkpoint = load_checkpoint(args.checkpoint, window=args.window) if args.window is not None else args.checkpoint
    try:
        manifest = export_artifacts(
            checkpoint,
            args.out,
            formats=args.formats,
            calib_dir=args.calib,
            force=args.force,
            progress=not args.quiet,
            heldout_dir=args.heldout,
            latency_runs=args.latency_runs,
        )
    except ExportInputError as exc:
        print(f"tinyio-export: error: {exc}", file=sys.stderr)
        return EXIT_UNUSABLE
    # OutputError (a busy, full, read-only, symlinked or mounted --out) reaches cli.main: one line, exit 2
    if args.json:
        print(json.dumps(manifest, indent=2, default=str))
    else:
        print(f"wrote {args.out} ({len(manifest['artifacts'])} artifact(s), manifest.json)\n")
        print(summary(manifest))
    return exit_code(manifest)
