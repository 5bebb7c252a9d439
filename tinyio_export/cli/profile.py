"""`tinyio-export profile`: params, FLOPs and peak memory beside the paper's Table I."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..onnx_profile import OnnxProfileError, format_onnx_profile_report, onnx_profile_report
from ..profiling_report import format_profile_report, profile_report
from ..util.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError
from .args import add_window_argument, dump_json

NAME = "profile"
HELP = "params, FLOPs and peak memory beside the paper's budget"
DESCRIPTION = (
    "Params, FLOPs (thop-style) and peak memory of a checkpoint's training and deploy "
    "forms beside the paper's Table I, or of an exported .onnx / .ort file (counted on its "
    "graph, with ONNX Runtime's measured memory beside it). One verdict against the budget: "
    "exit 0 within it, 1 over it, 2 for a file it cannot profile (a .tflite, .pte, .ptl, "
    "TorchScript .pt or .mlpackage is refused by name: profile the .onnx exported beside it)."
)

# Exported files profile does not read, by what they are: every artifact of one export is the same deploy model,
# so the .onnx beside it has its figures.
_OTHER_ARTIFACTS = {
    ".tflite": "a LiteRT (.tflite) file",
    ".pte": "an ExecuTorch program (.pte)",
    ".ptl": "a PyTorch Lite module (.ptl)",
    ".mlpackage": "a Core ML package (.mlpackage)",
    ".mlmodel": "a Core ML model (.mlmodel)",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `profile`."""
    p.add_argument(
        "checkpoint",
        nargs="?",
        help="a checkpoint (.pt/.pth), or an exported .onnx / .ort file; default: the bundled demo checkpoint",
    )
    p.add_argument(
        "--arch",
        choices=["tinyio", "r-resnet"],
        help="profile the paper's layout (random weights) instead of a checkpoint",
    )
    p.add_argument("--budget", help="budget TOML (default: models/<arch>/budget.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_window_argument(p)


def _is_torchscript(path: Path) -> bool:
    """A TorchScript archive (what `export` writes as tinyio.pt): a zip with a `code/` folder or constants.pkl."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            return any("/code/" in n or n.endswith("/constants.pkl") for n in archive.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


def refuse_other_formats(path: str | None) -> None:
    """UsageError, naming the format, for an exported file that is not .onnx/.ort (profile reads neither)."""
    if not path:
        return
    p = Path(path)
    kind = _OTHER_ARTIFACTS.get(p.suffix.lower())
    if kind is None and p.suffix.lower() in (".pt", ".pth") and p.is_file() and _is_torchscript(p):
        kind = "a TorchScript module, not a checkpoint"
    if kind is not None:
        raise UsageError(
            f"{path}: {kind}; profile reads a checkpoint (.pt/.pth) or an exported .onnx / .ort: profile the "
            f"{p.with_suffix('.onnx').name} exported beside it (every artifact of an export is the same deploy model)"
        )


def run(args: argparse.Namespace) -> int:
    """Print the profile of a checkpoint (or an .onnx/.ort) beside the budget; exit 1 over it."""
    refuse_other_formats(args.checkpoint)
    if args.checkpoint and Path(args.checkpoint).suffix.lower() in (".onnx", ".ort"):
        try:
            report = onnx_profile_report(args.checkpoint, budget_path=args.budget)
        except OnnxProfileError as exc:
            raise UsageError(str(exc)) from None
        if args.json:
            dump_json(report)
        else:
            print(format_onnx_profile_report(report))
        return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED
    report = profile_report(args.checkpoint, arch=args.arch, budget_path=args.budget, window=args.window)
    if args.json:
        dump_json(report)
    else:
        print(format_profile_report(report))
    return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED
