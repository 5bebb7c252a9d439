"""`tinyio-export fuse`: the deploy (fused, BatchNorm-free) checkpoint."""

from __future__ import annotations

import argparse

from ..checkpoint import load_checkpoint, save_checkpoint
from ..paths import bundled_checkpoint
from ..profile import count_params
from ..util.errors import EXIT_OK
from ..writes import guarded_output, refuse_overlaps
from .args import add_file_output_arguments, dump_json, new_output_file

NAME = "fuse"
HELP = "write the deploy (fused, BatchNorm-free) checkpoint"
DESCRIPTION = "Fuse every RepBlock and fold every BatchNorm; write a deploy checkpoint."


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `fuse`."""
    p.add_argument("checkpoint", nargs="?", help="checkpoint; default: the bundled demo checkpoint")
    p.add_argument("--out", required=True, help="output checkpoint path (e.g. deploy.pt)")
    add_file_output_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Write the deploy-form checkpoint of --checkpoint."""
    refuse_overlaps({"--out": args.out}, {"the checkpoint": args.checkpoint or bundled_checkpoint()})
    out = new_output_file(args.out, "--out", args.force)
    ckpt = load_checkpoint(args.checkpoint, window=args.window)

    deploy = ckpt.deploy_model()
    with guarded_output(out, directory=False, needed_bytes=8 * count_params(deploy) + 2**20):
        save_checkpoint(
            out, deploy, provenance={"source": str(ckpt.path), "source_sha256": ckpt.sha256, "made_by": "fuse"}
        )
    result = {
        "source": str(ckpt.path),
        "out": str(out),
        "form": "deploy",
        "params_train": count_params(ckpt.model),
        "params_deploy": count_params(deploy),
    }
    if args.json:
        dump_json(result)
    else:
        print(f"wrote {out}: deploy form, {result['params_deploy']:,} params (from {result['params_train']:,})")
    return EXIT_OK
