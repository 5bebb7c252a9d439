"""`tinyio-export` command line: thin wrappers that parse arguments and call the library.

Exit codes: 0 success, 1 a check failed (budget, parity), 2 unusable input (missing or unreadable files).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from ._version import __version__
from .budget import BudgetError
from .checkpoint import CheckpointError

EXIT_OK, EXIT_CHECK_FAILED, EXIT_UNUSABLE = 0, 1, 2


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


# Errors that mean "this input cannot be used": one line, exit 2, never a traceback.
_UNUSABLE: tuple[type[BaseException], ...] = (CheckpointError, BudgetError, UsageError, FileNotFoundError, FileExistsError)


def _dump_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=False, default=str))


# ----------------------------------------------------------------------------------------- profile
def _cmd_profile(args: argparse.Namespace) -> int:
    from .profiling_report import format_profile_report, profile_report

    report = profile_report(args.checkpoint, arch=args.arch, budget_path=args.budget)
    if args.json:
        _dump_json(report)
    else:
        print(format_profile_report(report))
    return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED


# -------------------------------------------------------------------------------------------- fuse
def _cmd_fuse(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint, save_checkpoint
    from .profile import count_params
    from .reparam import reparameterize

    ckpt = load_checkpoint(args.checkpoint)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists; pass --force to overwrite it")
    deploy = ckpt.model if ckpt.form == "deploy" else reparameterize(ckpt.model)
    save_checkpoint(out, deploy, provenance={"source": str(ckpt.path), "source_sha256": ckpt.sha256, "made_by": "fuse"})
    result = {"source": str(ckpt.path), "out": str(out), "form": "deploy",
              "params_train": count_params(ckpt.model), "params_deploy": count_params(deploy)}
    if args.json:
        _dump_json(result)
    else:
        print(f"wrote {out}: deploy form, {result['params_deploy']:,} params (from {result['params_train']:,})")
    return EXIT_OK


# --------------------------------------------------------------------------------------- the parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tinyio-export",
        description="Export a trained TinyIO inertial-odometry network to phones, verify it, profile it.",
        epilog="Exit codes: 0 ok, 1 a check failed, 2 unusable input.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("profile", help="params, FLOPs and peak memory beside the paper's budget",
                       description="Params, FLOPs (thop-style) and peak memory of the training and deploy "
                                   "forms, beside the paper's Table I. Exits 1 when the deploy model is over budget.")
    p.add_argument("checkpoint", nargs="?", help="checkpoint (.pt/.pth); default: the bundled demo checkpoint")
    p.add_argument("--arch", choices=["tinyio", "r-resnet"], help="profile the paper's layout (random weights) instead of a checkpoint")
    p.add_argument("--budget", help="budget TOML (default: models/<arch>/budget.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_profile)

    p = sub.add_parser("fuse", help="write the deploy (fused, BatchNorm-free) checkpoint",
                       description="Fuse every RepBlock and fold every BatchNorm; write a deploy checkpoint.")
    p.add_argument("checkpoint", nargs="?", help="checkpoint; default: the bundled demo checkpoint")
    p.add_argument("--out", required=True, help="output checkpoint path (e.g. deploy.pt)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_fuse)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


# Commands registered by other modules' `register_cli(subparsers)` (kept in one list, in help order).
_EXTRA_COMMANDS: list[Callable[[Any], None]] = []


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except _UNUSABLE as exc:
        message = str(exc) if not isinstance(exc, (FileNotFoundError, FileExistsError)) or not exc.filename else f"{exc.strerror}: {exc.filename}"
        print(f"tinyio-export: error: {message}", file=sys.stderr)
        return EXIT_UNUSABLE
    except KeyboardInterrupt:
        print("tinyio-export: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
