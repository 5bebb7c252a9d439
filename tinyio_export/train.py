"""Training (and fine-tuning) as in the paper and RoNIN: Adam 1e-4, MSE, ReduceLROnPlateau, stop below 1e-6.

Deterministic for a fixed seed on CPU (seeded torch and numpy generators, fixed thread count);
resumable: after every epoch the whole state goes to `<out>.resume` (atomically), and `resume=True`
continues from it. `resume=True` without that state, an existing `out` (or state) without `resume`/`force`,
and a `.resume` that is not ours (corrupt, random bytes, pickled code, wrong fields) are TrainInputError:
never a silent run from scratch over an earlier one.
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .checkpoint import save_checkpoint
from .console import Progress, info
from .data.augment import PRESETS, augment_batch
from .data.windows import WindowSet, rotate_horizontally
from .nets import ModelConfig, build_model, default_config
from .util.files import atomic_write
from .writes import guarded_output


class TrainInputError(ValueError):
    """Training cannot start as asked (no resume state, an output in the way, an unusable .resume): exit 2."""


# what a `.resume` file holds (written by `train` below), checked before anything is loaded from it
_RESUME_FIELDS = {"settings": dict, "model": dict, "optimizer": dict, "scheduler": dict, "torch_rng": torch.Tensor,
                  "state": dict}
_STATE_FIELDS = {"epoch": int, "best_val": float, "history": list}


def load_resume_state(path: Path) -> dict[str, Any]:
    """The contents of a `.resume` file, weights-only and checked field by field (TrainInputError otherwise)."""
    hint = "remove it to start over (with --force), or point --out at the run it belongs to"
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # random bytes, a truncated file, pickled code (weights_only refuses it)
        lines = str(exc).strip().splitlines()
        reason = "it pickles objects other than tensors (loading it would run code)" if "weights" in str(exc).lower() \
            else (lines[0][:160] if lines else type(exc).__name__)
        raise TrainInputError(f"{path}: not a usable resume state ({reason}); {hint}") from None
    bad = [k for k, kind in _RESUME_FIELDS.items() if not isinstance(saved, dict) or not isinstance(saved.get(k), kind)]
    state = saved.get("state") if isinstance(saved, dict) else None
    if not bad and isinstance(state, dict):
        bad = [f"state.{k}" for k, kind in _STATE_FIELDS.items()
               if not isinstance(state.get(k), kind) or isinstance(state.get(k), bool)]
        if not bad and state["epoch"] > 0 and not isinstance(state.get("best_state"), dict):
            bad = ["state.best_state"]
    if bad:
        raise TrainInputError(f"{path}: not a resume state of tinyio-export train (missing or wrong: "
                              f"{', '.join(bad[:6])}); {hint}")
    return saved


def _check_start(out: Path, resume_path: Path, resume: bool, force: bool) -> None:
    if resume and not resume_path.is_file():
        raise TrainInputError(f"--resume: no resume state {resume_path} (nothing to continue"
                              + (f"; {out} exists: pass --force instead of --resume to replace it)" if out.exists()
                                 else "); train without --resume to start a run"))
    if not resume and not force:
        for path in (out, resume_path):
            if path.exists():
                raise TrainInputError(f"{path} exists; pass --force to start over (or --resume to continue its run)")


@dataclass(frozen=True)
class TrainSettings:
    arch: str = "tinyio"
    epochs: int = 40
    batch_size: int = 128
    lr: float = 1e-4
    min_lr: float = 1e-6
    plateau_patience: int = 3
    plateau_factor: float = 0.1
    seed: int = 0
    threads: int = 1
    max_batches_per_epoch: int | None = None  # cap for quick runs (tests, smoke checks)
    augment: str = "none"  # a preset of data.augment.PRESETS ("robust": for other phones, people, carries)


def _evaluate_loss(model: nn.Module, data: WindowSet, batch_size: int) -> float:
    model.eval()
    total, count = 0.0, 0
    with torch.no_grad():
        for start in range(0, len(data), 512):
            x, y = data.batch(np.arange(start, min(start + 512, len(data))))
            total += float(nn.functional.mse_loss(model(torch.from_numpy(x)), torch.from_numpy(y), reduction="sum"))
            count += y.size
    return total / max(count, 1)


def train(
    train_data: WindowSet, val_data: WindowSet, out: str | os.PathLike, settings: TrainSettings,
    *, resume: bool = False, provenance: dict[str, Any] | None = None, progress: bool | None = None,
    config: ModelConfig | None = None, init_state: dict[str, torch.Tensor] | None = None, force: bool = False,
) -> dict[str, Any]:
    """Train a fresh model (or resume), write the best-validation model to `out`; returns the history.

    `config` defaults to the paper's layout of `settings.arch`; `init_state` (a training-form state_dict of
    that config) starts from trained weights instead of a random init: fine-tuning. A resume file wins over it.
    `resume`: continue from `<out>.resume` (which must exist); `force`: start over even if `out` or its resume
    state exist. TrainInputError (exit 2) otherwise.
    """
    config = config or default_config(settings.arch)
    if settings.augment not in PRESETS:
        raise TrainInputError(f"unknown augmentation {settings.augment!r} (one of {', '.join(PRESETS)})")
    if len(train_data) == 0 or len(val_data) == 0:
        raise ValueError("training needs at least one training and one validation window")
    out = Path(out)
    resume_path = out.with_name(out.name + ".resume")

    # the lock on `out` covers its `.resume` too; a checkpoint and a resume state: about 4 x the weights each
    with guarded_output(out, directory=False, needed_bytes=16 * sum(p.numel() for p in build_model(config).parameters())
                        + 2 ** 20):
        _check_start(out, resume_path, resume, force)
        return _train(train_data, val_data, out, resume_path, settings, resume=resume, provenance=provenance,
                      progress=progress, config=config, init_state=init_state)


def _train(train_data: WindowSet, val_data: WindowSet, out: Path, resume_path: Path, settings: TrainSettings, *,
           resume: bool, provenance: dict[str, Any] | None, progress: bool | None,
           config: ModelConfig, init_state: dict[str, torch.Tensor] | None = None) -> dict[str, Any]:
    torch.set_num_threads(settings.threads)
    torch.manual_seed(settings.seed)
    model = build_model(config)
    if init_state is not None:
        model.load_state_dict(init_state)
    optimizer = torch.optim.Adam(model.parameters(), lr=settings.lr)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode="min", factor=settings.plateau_factor, patience=settings.plateau_patience)
    state = {"epoch": 0, "best_val": float("inf"), "best_state": None, "history": []}
    if resume:
        saved = load_resume_state(resume_path)
        mine, theirs = asdict(settings), dict(saved["settings"])
        mine.pop("epochs"), theirs.pop("epochs")  # extending the epoch limit is what resuming is for
        if mine != theirs:
            changed = sorted(k for k in mine if mine[k] != theirs.get(k))
            raise TrainInputError(f"{resume_path} was written with other settings ({', '.join(changed)}); "
                                  "remove it or match them")
        try:
            model.load_state_dict(saved["model"])
            optimizer.load_state_dict(saved["optimizer"])
            scheduler.load_state_dict(saved["scheduler"])
            torch.set_rng_state(saved["torch_rng"])
            if saved["state"]["best_state"] is not None:
                build_model(config).load_state_dict(saved["state"]["best_state"])
        except (RuntimeError, ValueError, KeyError, TypeError) as exc:
            lines = str(exc).strip().splitlines()
            raise TrainInputError(f"{resume_path}: does not fit this model and optimizer "
                                  f"({lines[0][:160] if lines else type(exc).__name__})") from None
        state = saved["state"]
        info(f"resuming from {resume_path} after epoch {state['epoch']}")

    while state["epoch"] < settings.epochs and optimizer.param_groups[0]["lr"] >= settings.min_lr:
        epoch = state["epoch"]
        rng = np.random.default_rng([settings.seed, epoch])  # per-epoch stream: resuming replays it exactly
        order = rng.permutation(len(train_data))
        n_batches = -(-len(order) // settings.batch_size)
        if settings.max_batches_per_epoch:
            n_batches = min(n_batches, settings.max_batches_per_epoch)
        bar = Progress(n_batches, f"epoch {epoch + 1}/{settings.epochs}", enabled=progress)
        model.train()
        running, start_time = 0.0, time.perf_counter()
        for b in range(n_batches):
            rows = order[b * settings.batch_size:(b + 1) * settings.batch_size]
            x, y = augment_batch(train_data, rows, rng, PRESETS[settings.augment])
            x, y = rotate_horizontally(x, y, rng.uniform(0, 2 * np.pi, len(rows)))
            loss = nn.functional.mse_loss(model(torch.from_numpy(x)), torch.from_numpy(y))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            running += loss.item()
            bar.update(1, f"loss {running / (b + 1):.4f}")
        bar.close()
        val = _evaluate_loss(model, val_data, settings.batch_size)
        scheduler.step(val)
        record = {"epoch": epoch + 1, "train_loss": running / n_batches, "val_loss": val,
                  "lr": optimizer.param_groups[0]["lr"], "seconds": time.perf_counter() - start_time}
        state["history"].append(record)
        if val < state["best_val"]:
            state["best_val"] = val
            state["best_state"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
        state["epoch"] = epoch + 1
        info(f"epoch {epoch + 1}: train {record['train_loss']:.4f}  val {val:.4f}  lr {record['lr']:.1e}  "
             f"{record['seconds']:.0f} s")
        payload = {"settings": asdict(settings), "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                   "scheduler": scheduler.state_dict(), "torch_rng": torch.get_rng_state(), "state": state}
        atomic_write(resume_path, lambda tmp: torch.save(payload, tmp))

    best = build_model(config)
    best.load_state_dict(state["best_state"])
    save_checkpoint(out, best.eval(), provenance={
        "made_by": "train", "settings": asdict(settings), "best_val_loss": state["best_val"],
        "epochs_run": state["epoch"], "history": state["history"], **dict(provenance or {}),
    })
    return {"out": str(out), "best_val_loss": state["best_val"], "history": state["history"],
            "resume_file": str(resume_path)}
