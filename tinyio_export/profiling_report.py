"""The `profile` report: both forms of a model, beside the paper's figures and the budget."""
from __future__ import annotations

import os
from typing import Any

from .budget import check_budget, load_budget, paper_notes, within_budget
from .checkpoint import load_checkpoint
from .console import footnotes, table
from .nets import build_model, default_config
from .paths import bundled_checkpoint
from .profile import profile_model
from .reparam import reparameterize

_LABELS = {"params": "params", "flops": "FLOPs (thop)", "macs": "MACs", "peak_memory_mb": "peak memory (MB)"}


def profile_report(
    checkpoint: str | os.PathLike | None = None,
    *,
    arch: str | None = None,
    budget_path: str | os.PathLike | None = None,
    window: int | None = None,
) -> dict[str, Any]:
    """Profile a checkpoint (or, with `arch`, the paper's layout with random weights) in both forms.

    Returns {source, arch, train, deploy, paper, budget, within_budget}; `train` is None for a deploy checkpoint.
    """
    if checkpoint is None and arch is None and not bundled_checkpoint().is_file():
        arch = "tinyio"  # no demo checkpoint yet: the layout alone has the same counts
    if arch is not None and checkpoint is None:
        model, source = build_model(default_config(arch)).eval(), f"--arch {arch} (random weights)"
        form = "train"
    else:
        ckpt = load_checkpoint(checkpoint, window=window)
        model, source, form = ckpt.model, str(ckpt.path), ckpt.form
    config = model.config
    train = profile_model(model).as_dict() if form == "train" else None
    deploy_model = model if form == "deploy" else reparameterize(model)
    deploy = profile_model(deploy_model).as_dict()
    budget = load_budget(budget_path, arch=config.arch)
    checks = check_budget(deploy, budget)
    return {
        "source": source, "arch": config.arch, "input_shape": [1, config.in_channels, config.window],
        "train": train, "deploy": deploy, "paper": budget.paper, "budget": checks,
        "budget_file": str(budget.path), "within_budget": within_budget(checks),
    }


def _ratio(value: float | None, ref: float | None) -> str:
    return f"{value / ref:.3f}" if value is not None and ref else "-"


def _fmt(metric: str, value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:,.3f}" if metric == "peak_memory_mb" else f"{int(value):,}"


def format_profile_report(report: dict[str, Any]) -> str:
    """The terminal table of a profile report."""
    paper = report["paper"]
    rows = []
    for metric, label in _LABELS.items():
        train = report["train"][metric] if report["train"] else None
        deploy = report["deploy"][metric]
        p_train = paper.get("train", {}).get(metric)
        p_deploy = paper.get("deploy", {}).get(metric)
        check = report["budget"].get(metric)
        rows.append([
            label, _fmt(metric, train), _fmt(metric, p_train), _ratio(train, p_train),
            _fmt(metric, deploy), _fmt(metric, p_deploy), _ratio(deploy, p_deploy),
            _fmt(metric, check["limit"]) if check else "-", ("ok" if check["ok"] else "OVER") if check else "",
        ])
    head = ["", "train", "paper", "ratio", "deploy", "paper", "ratio", "limit", "budget"]
    verdict = "within budget" if report["within_budget"] else "OVER BUDGET"
    notes = ["ratio: ours / the paper's; limit: what the deploy model is held to (models/<arch>/budget.toml)."]
    notes += paper_notes(report["arch"])
    return (
        f"{report['arch']} profile of {report['source']}\n"
        f"batch 1, input {tuple(report['input_shape'])}, float32, CPU; FLOPs thop-style (docs/profiling.md)\n\n"
        + table(head, rows)
        + "\n\n" + footnotes(notes)
        + f"\n\ndeploy model {verdict} ({report['budget_file']})"
    )
