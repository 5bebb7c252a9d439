"""Checkpoint I/O: safe loading (weights only), config inference, strict key checks, atomic saving."""
from __future__ import annotations

import datetime as _dt
import hashlib
import os
import pickle
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

from ._version import __version__
from .nets import ModelConfig, RResNetConfig, TinyIOConfig, build_model, config_from_dict, config_to_dict
from .paths import bundled_checkpoint
from .reparam import is_deploy_form

FORMAT_NAME = "tinyio-export.checkpoint"
FORMAT_VERSION = 1
_WRAPPER_KEYS = ("model_state_dict", "state_dict", "model", "net")
_PREFIXES = ("module.", "_orig_mod.")


class CheckpointError(Exception):
    """A checkpoint that cannot be used; the message is one line that names the file."""


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model in eval mode plus what we know about where it came from."""

    model: nn.Module
    config: ModelConfig
    form: str  # "train" or "deploy"
    path: Path | None
    sha256: str | None
    provenance: dict[str, Any] = field(default_factory=dict)


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _read(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only" in str(exc).lower() or "weights_only" in str(exc):
            raise CheckpointError(
                f"{path}: refused: loading it would run code (it pickles objects other than tensors and plain "
                "containers); only weights-only checkpoints are accepted"
            ) from None
        raise CheckpointError(f"{path}: not a readable checkpoint ({_first_line(exc)})") from None
    except Exception as exc:  # torch.load raises many types on garbage (RuntimeError, EOFError, KeyError, …)
        raise CheckpointError(f"{path}: not a readable checkpoint, truncated or corrupt ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


def _is_state_dict(obj: Any) -> bool:
    return isinstance(obj, Mapping) and len(obj) > 0 and all(isinstance(v, torch.Tensor) for v in obj.values())


def _unwrap(obj: Any, path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The state_dict and our metadata (empty for foreign checkpoints) of a loaded object."""
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path}: not a checkpoint (holds a {type(obj).__name__}, not a dict)")
    if obj.get("format") == FORMAT_NAME:
        return dict(obj["state_dict"]), {k: v for k, v in obj.items() if k != "state_dict"}
    if _is_state_dict(obj):
        return dict(obj), {}
    for key in _WRAPPER_KEYS:
        if key in obj and _is_state_dict(obj[key]):
            meta = {"config": obj["config"]} if isinstance(obj.get("config"), Mapping) else {}
            return dict(obj[key]), meta
    raise CheckpointError(
        f"{path}: no state_dict found (looked for a bare state_dict and the keys {', '.join(_WRAPPER_KEYS)})"
    )


def strip_prefixes(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Remove DataParallel's `module.` and torch.compile's `_orig_mod.` prefixes."""
    out = {}
    for key, value in state_dict.items():
        changed = True
        while changed:
            changed = False
            for prefix in _PREFIXES:
                if key.startswith(prefix):
                    key, changed = key[len(prefix):], True
        out[key] = value
    return out


def _infer_window(config_cls: type, in_dim: int, **fields: Any) -> int:
    default = config_cls(**fields)
    if default.head_in_dim == in_dim:
        return default.window
    for window in range(8, 4096):  # the smallest window with that head length
        if config_cls(**{**fields, "window": window}).head_in_dim == in_dim:
            return window
    raise CheckpointError(f"no window length gives a head input length of {in_dim}")


def infer_config(state_dict: Mapping[str, torch.Tensor]) -> tuple[ModelConfig, str]:
    """Guess the config and form ('train'/'deploy') of a state_dict from its key names and shapes.

    Strides are not visible in shapes: the paper's (first block of each stage strides by 2) are assumed.
    """
    sd = state_dict
    if "input_block.0.weight" in sd:
        form = "deploy" if "input_block.0.bias" in sd else "train"
        groups: dict[int, set[int]] = {}
        for key in sd:
            if m := re.match(r"residual_groups\.(\d+)\.(\d+)\.", key):
                groups.setdefault(int(m[1]), set()).add(int(m[2]))
        base = sd["input_block.0.weight"]
        conv1 = sd["residual_groups.0.0.conv1.weight"]
        trans = sd["output_block.transition.0.weight"]
        fc0 = sd["output_block.fc.0.weight"]
        fields = dict(
            in_channels=base.shape[1], base_width=base.shape[0], kernel_size=conv1.shape[2],
            group_sizes=tuple(len(groups[g]) for g in sorted(groups)), head_transition=trans.shape[0],
            head_fc=fc0.shape[0], out_dim=sd["output_block.fc.6.weight"].shape[0],
        )
        fields["window"] = _infer_window(RResNetConfig, fc0.shape[1] // trans.shape[0], **fields)
        return RResNetConfig(**fields), form
    if any(k.startswith("stem.") for k in sd):
        form = "deploy" if "stem.fused.weight" in sd else "train"
        conv = "fused" if form == "deploy" else "conv3.conv"
        blocks: dict[int, set[int]] = {}
        for key in sd:
            if m := re.match(r"stages\.(\d+)\.(\d+)\.", key):
                blocks.setdefault(int(m[1]), set()).add(int(m[2]))
        stages = sorted(blocks)
        widths = tuple(sd[f"stages.{s}.0.rep.{conv}.weight"].shape[0] for s in stages)
        stem = sd[f"stem.{conv}.weight"]
        use_dpaa = "stages.0.0.attn.fc1.weight" in sd
        fields: dict[str, Any] = dict(
            in_channels=stem.shape[1], stem_width=stem.shape[0], stage_widths=widths,
            stage_depths=tuple(len(blocks[s]) for s in stages), stage_strides=(2,) * len(stages),
            end_width=sd[f"end.{conv}.weight"].shape[0], use_dpaa=use_dpaa,
            identity_bn=any(k.endswith("rep.identity.running_var") or k.endswith("identity.running_var") for k in sd),
            head_transition=sd["head.transition.0.weight"].shape[0], head_fc=sd["head.fc.0.weight"].shape[0],
            out_dim=sd["head.fc.6.weight"].shape[0],
        )
        if use_dpaa:
            hidden = sd["stages.0.0.attn.fc1.weight"].shape[0]
            if max(1, widths[0] // 32) != hidden:
                fields["dpaa_reduction"] = max(1, widths[0] // hidden)
            fields["dpaa_kernel"] = sd["stages.0.0.attn.temporal.weight"].shape[2]
        in_dim = sd["head.fc.0.weight"].shape[1] // fields["head_transition"]
        fields["window"] = _infer_window(TinyIOConfig, in_dim, **fields)
        return TinyIOConfig(**fields), form
    raise CheckpointError("cannot tell the architecture from the keys (neither TinyIO's `stem.*` nor RoNIN's `input_block.*`)")


def _load_strict(model: nn.Module, state_dict: Mapping[str, torch.Tensor], path: Path) -> None:
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    shapes = sorted(
        f"{k} {tuple(state_dict[k].shape)} != {tuple(expected[k].shape)}"
        for k in set(expected) & set(state_dict)
        if state_dict[k].shape != expected[k].shape
    )
    problems = []
    for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", shapes)):
        if keys:
            shown = ", ".join(keys[:8]) + (f", … ({len(keys)} in all)" if len(keys) > 8 else "")
            problems.append(f"{label}: {shown}")
    if problems:
        raise CheckpointError(f"{path}: weights do not fit the model ({'; '.join(problems)})")
    model.load_state_dict(state_dict, strict=True)


def load_checkpoint(path: str | os.PathLike | None = None) -> Checkpoint:
    """Load a checkpoint (ours, RoNIN's, or a bare/wrapped state_dict) strictly, weights only.

    With no path, the bundled demo checkpoint. Raises CheckpointError with a one-line message.
    """
    path = Path(path) if path is not None else bundled_checkpoint()
    obj = _read(path)
    state_dict, meta = _unwrap(obj, path)
    state_dict = strip_prefixes(state_dict)
    bad = [k for k, v in state_dict.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise CheckpointError(f"{path}: non-finite weights in {', '.join(bad[:8])}")
    try:
        if "config" in meta:
            config = config_from_dict(dict(meta["config"]))
            form = meta.get("form") or infer_config(state_dict)[1]
        else:
            config, form = infer_config(state_dict)
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: unusable config ({_first_line(exc)})") from None
    if form not in ("train", "deploy"):
        raise CheckpointError(f"{path}: unknown form {form!r}")
    model = build_model(config, deploy=form == "deploy")
    _load_strict(model, state_dict, path)
    return Checkpoint(
        model=model.eval(), config=config, form=form, path=path, sha256=file_sha256(path),
        provenance=dict(meta.get("provenance", {})),
    )


def atomic_write(path: str | os.PathLike, write: Any) -> Path:
    """Call write(tmp_path) then rename onto `path`, so no half-written file ever has the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a finished file gets the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_checkpoint(
    path: str | os.PathLike, model: nn.Module, *, provenance: Mapping[str, Any] | None = None
) -> Path:
    """Write our format (config, state_dict, form, provenance) atomically; returns the path."""
    config = getattr(model, "config", None)
    if not isinstance(config, (TinyIOConfig, RResNetConfig)):
        raise TypeError("save_checkpoint needs a tinyio_export network (with a .config)")
    payload = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "arch": config.arch,
        "config": config_to_dict(config),
        "form": "deploy" if is_deploy_form(model) else "train",
        "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
        "provenance": {
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "tinyio_export": __version__,
            "torch": str(torch.__version__),
            **dict(provenance or {}),
        },
    }
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))
