"""Checkpoint I/O: safe loading (weights only), config inference, strict key checks, atomic saving.

Loading checks in this order, each failure one line (CheckpointError): the file is a torch checkpoint at all
(zip or pickle, weights only); it holds a state_dict of tensors; the config (ours, or inferred from the
tensors' names and shapes, with the window from RoNIN's `config.json` or `--window`) is within bounds; the
tensors' shapes equal those of the model the config describes, compared on torch's `meta` device (no memory)
before the model is built for real. A config claiming widths of 16384 is refused without allocating them.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

from ._version import __version__
from .limits import MAX_WINDOW
from .nets import ModelConfig, RResNetConfig, TinyIOConfig, build_model, config_from_dict, config_to_dict
from .nets.rresnet import rresnet_layout
from .nets.tinyio import tinyio_layout
from .paths import bundled_checkpoint
from .reparam import is_deploy_form, reparameterize
from .util.errors import first_line
from .util.files import atomic_write, file_sha256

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
    _deploy: nn.Module | None = field(default=None, init=False, repr=False, compare=False)

    def deploy_model(self) -> nn.Module:
        """The deploy form (RepBlocks fused, BatchNorm folded), made once and shared by everything that needs it
        (export, verify's budget, the deploy report): one loaded checkpoint flows down a job."""
        if self._deploy is None:
            deploy = self.model if self.form == "deploy" else reparameterize(self.model.eval())
            problems = tensor_problems(deploy.state_dict())
            if problems:  # e.g. a BatchNorm whose fold overflows float32: refused as the loader refuses such weights
                raise CheckpointError(f"{self.path}: its deploy form (fused, BatchNorm folded) has "
                                      f"{'; '.join(problems)}")
            self._deploy = deploy
        return self._deploy


_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's archive format (torch >= 1.6)
_PICKLE_MAGIC = b"\x80"  # a pickle of protocol 2+ (torch.save's legacy format)


def _read(path: Path) -> Any:
    if not path.is_file():
        what = "is a directory, not a checkpoint file" if path.is_dir() else "no such checkpoint file"
        raise CheckpointError(f"{path}: {what}")
    try:
        with open(path, "rb") as handle:
            magic = handle.read(4)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not (magic.startswith(_ZIP_MAGIC) or magic.startswith(_PICKLE_MAGIC)):
        raise CheckpointError(f"{path}: not a checkpoint (neither a torch.save archive nor a pickle)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        if "GLOBAL" in text or "global" in text:  # the weights-only unpickler met a class or function to call
            raise CheckpointError(
                f"{path}: refused: loading it would run code (it pickles objects other than tensors and plain "
                "containers); only weights-only checkpoints are accepted"
            ) from None
        raise CheckpointError(f"{path}: not a checkpoint torch can read weights-only ({_reason(text)})") from None
    except Exception as exc:  # torch.load raises many types on garbage (RuntimeError, EOFError, KeyError, …)
        raise CheckpointError(
            f"{path}: not a readable checkpoint, truncated or corrupt ({first_line(exc, with_type=False, limit=200)})"
        ) from None


def _reason(text: str) -> str:
    """The line of a weights-only unpickler error that says what it met (e.g. 'Unsupported operand 95')."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for line in lines:
        if line.startswith(("Unsupported", "Trying", "Can only")):
            return line[:200]
    return lines[-1][:200] if lines else "unreadable"


def _is_state_dict(obj: Any) -> bool:
    return isinstance(obj, Mapping) and len(obj) > 0 and all(isinstance(v, torch.Tensor) for v in obj.values())


def _tensors_only(state_dict: Any, path: Path, where: str) -> dict[str, torch.Tensor]:
    """`state_dict` as a dict of tensors with string keys, else one line naming the first offender."""
    if not isinstance(state_dict, Mapping) or not state_dict:
        raise CheckpointError(f"{path}: {where} is not a non-empty dict of tensors "
                              f"(holds a {type(state_dict).__name__})")
    for key, value in state_dict.items():
        if not isinstance(key, str):
            raise CheckpointError(f"{path}: {where} has a key {key!r} that is not a string")
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"{path}: {where}[{key!r}] is a {type(value).__name__}, not a tensor")
    return dict(state_dict)


def _unwrap(obj: Any, path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The state_dict and our metadata (empty for foreign checkpoints) of a loaded object."""
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path}: not a checkpoint (holds a {type(obj).__name__}, not a dict)")
    if obj.get("format") == FORMAT_NAME:
        if "state_dict" not in obj:
            raise CheckpointError(f"{path}: has the {FORMAT_NAME} format marker but no state_dict")
        meta = {k: v for k, v in obj.items() if k not in ("state_dict", "model_state_dict")}
        if "config" in meta and not isinstance(meta["config"], Mapping):
            raise CheckpointError(f"{path}: config is a {type(meta['config']).__name__}, not a dict")
        return _tensors_only(obj["state_dict"], path, "state_dict"), meta
    if _is_state_dict(obj):
        return dict(obj), {}
    for key in _WRAPPER_KEYS:
        if key in obj and isinstance(obj[key], Mapping):
            meta = {"config": obj["config"]} if isinstance(obj.get("config"), Mapping) else {}
            return _tensors_only(obj[key], path, key), meta
    raise CheckpointError(
        f"{path}: no state_dict found (looked for a bare state_dict and the keys {', '.join(_WRAPPER_KEYS)})"
    )


def strip_prefixes(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Remove DataParallel's `module.` and torch.compile's `_orig_mod.` prefixes.

    Two keys that name the same tensor once stripped (`module.stem.w` and `stem.w`) are refused (CheckpointError):
    which copy is the model's cannot be told, and keeping the last would pick one silently."""
    out: dict[str, torch.Tensor] = {}
    original: dict[str, str] = {}
    for raw, value in state_dict.items():
        key, changed = raw, True
        while changed:
            changed = False
            for prefix in _PREFIXES:
                if key.startswith(prefix):
                    key, changed = key[len(prefix):], True
        if key in out:
            raise CheckpointError(f"the keys {original[key]!r} and {raw!r} both name the tensor {key!r} (a "
                                  "DataParallel/torch.compile prefix on one copy): which one is the model's is "
                                  "ambiguous")
        out[key], original[key] = value, raw
    return out


def tensor_problems(state_dict: Mapping[str, torch.Tensor]) -> list[str]:
    """What makes a state_dict's tensors unusable as weights, one phrase per kind (empty: none).

    Refused: tensors without data (`meta`) or on another device than the CPU, sparse or quantized tensors,
    complex values, non-finite floats, and a negative BatchNorm `running_var` (its square root, which fusion and
    eval-mode BatchNorm take, is NaN). The checks read only dtype/layout/device before touching any values."""
    kinds: dict[str, list[str]] = {}

    def note(kind: str, key: str) -> None:
        kinds.setdefault(kind, []).append(key)

    for key, value in state_dict.items():
        if value.is_meta:
            note("tensors on the meta device (no data)", key)
        elif value.device.type != "cpu":
            note(f"tensors on {value.device.type}", key)
        elif value.layout != torch.strided:
            note(f"sparse tensors ({str(value.layout).replace('torch.', '')})", key)
        elif value.is_quantized:
            note("quantized tensors", key)
        elif value.is_complex():
            note("complex tensors", key)
        elif value.is_floating_point() and not bool(torch.isfinite(value).all()):
            note("non-finite weights", key)
        elif key.endswith("running_var") and value.numel() and bool((value < 0).any()):
            note("negative BatchNorm running_var (its square root is NaN)", key)
    return [f"{kind} in {', '.join(keys[:8])}" + (f", … ({len(keys)} in all)" if len(keys) > 8 else "")
            for kind, keys in kinds.items()]


def window_candidates(config_cls: type, in_dim: int, **fields: Any) -> range:
    """Every window length whose layout gives the head `in_dim` samples (the head length rises with the window,
    so they form one range; empty when none does)."""
    def head(window: int) -> int:
        return config_cls(**{**fields, "window": window}).head_in_dim

    def first_at_least(target: int) -> int:  # bisection: smallest window with head(window) >= target
        lo, hi = 2, MAX_WINDOW + 1
        while lo < hi:
            mid = (lo + hi) // 2
            try:
                ok = head(mid) >= target
            except ValueError:  # too short for the layout: no sample reaches the head
                ok = False
            if ok:
                hi = mid
            else:
                lo = mid + 1
        return lo

    start, stop = first_at_least(in_dim), first_at_least(in_dim + 1)
    return range(start, stop) if start <= MAX_WINDOW else range(0)


def _choose_window(config_cls: type, in_dim: int, window: int | None, source: str, **fields: Any) -> int:
    """The window: `window` when given (checked against the head), else the only fitting one, else the default.

    Ambiguity (the head length fits several windows, none of them the paper's 200) is refused: a RoNIN model
    trained with --window_size 400 has the same head as windows 385-400, and picking 385 exports a wrong model.
    """
    fits = window_candidates(config_cls, in_dim, **fields)
    span = f"{fits.start}-{fits.stop - 1}" if len(fits) > 1 else (str(fits.start) if fits else "none")
    if window is not None:
        if window not in fits:
            raise CheckpointError(f"window {window} ({source}) does not fit the head's input length {in_dim} "
                                  f"(windows that do: {span})")
        return window
    default = config_cls(**fields).window
    if not fits:
        raise CheckpointError(f"no window length gives a head input length of {in_dim}")
    if len(fits) == 1:
        return fits.start
    if default in fits:
        return default
    raise CheckpointError(
        f"the window is ambiguous: the head's input length {in_dim} fits windows {span}; pass --window "
        "(RoNIN writes window_size to config.json in the run folder above checkpoints/)")


def _shape(sd: Mapping[str, torch.Tensor], key: str, ndim: int) -> tuple[int, ...]:
    """The shape of `sd[key]`, checked to have `ndim` dimensions, all of them non-zero."""
    if key not in sd:
        raise CheckpointError(f"missing tensor {key}")
    shape = tuple(sd[key].shape)
    if len(shape) != ndim:
        raise CheckpointError(f"{key} has shape {list(shape)}, expected a {ndim}-D tensor")
    if 0 in shape:
        raise CheckpointError(f"{key} has shape {list(shape)}: a zero-width layer")
    return shape


def infer_config(state_dict: Mapping[str, torch.Tensor], *, window: int | None = None,
                 window_source: str = "--window") -> tuple[ModelConfig, str]:
    """Guess the config and form ('train'/'deploy') of a state_dict from its key names and shapes.

    Strides are not visible in shapes: the paper's (first block of each stage strides by 2) are assumed.
    The window is only visible through the head's input length: `window` (e.g. RoNIN's config.json) picks
    one, otherwise see `_choose_window`.
    """
    sd = state_dict
    try:
        if "input_block.0.weight" in sd:
            return _infer_rresnet(sd, window, window_source)
        if any(k.startswith("stem.") for k in sd):
            return _infer_tinyio(sd, window, window_source)
    except ValueError as exc:  # a config the shapes imply but the bounds refuse
        raise CheckpointError(
            f"the tensors describe an unusable layout ({first_line(exc, with_type=False, limit=200)})"
        ) from None
    raise CheckpointError(
        "cannot tell the architecture from the keys (neither TinyIO's `stem.*` nor RoNIN's `input_block.*`)"
    )


def _infer_rresnet(sd: Mapping[str, torch.Tensor], window: int | None, source: str) -> tuple[ModelConfig, str]:
    fields, form, in_dim = _layout(rresnet_layout, sd)
    fields["window"] = _choose_window(RResNetConfig, in_dim, window, source, **fields)
    return RResNetConfig(**fields), form


def _infer_tinyio(sd: Mapping[str, torch.Tensor], window: int | None, source: str) -> tuple[ModelConfig, str]:
    fields, form, in_dim = _layout(tinyio_layout, sd)
    fields["window"] = _choose_window(TinyIOConfig, in_dim, window, source, **fields)
    return TinyIOConfig(**fields), form


def _layout(read: Any, sd: Mapping[str, torch.Tensor]) -> tuple[dict[str, Any], str, int]:
    """A network's `*_layout` reader (nets: the key names are the blocks' own) on `sd`, its gaps as CheckpointError."""
    try:
        return read(sd.keys(), lambda key, ndim: _shape(sd, key, ndim))
    except KeyError as exc:
        raise CheckpointError(str(exc.args[0])) from None


def ronin_run_config(path: Path) -> tuple[dict[str, Any], Path] | None:
    """RoNIN's `config.json` for a checkpoint: beside the file, or in the run folder above `checkpoints/`.

    RoNIN's `ronin_resnet.py` writes `vars(args)` (with `window_size`, `arch`) to `<out_dir>/config.json` and
    the weights to `<out_dir>/checkpoints/checkpoint_*.pt`. None when there is no such file.
    """
    candidates = [path.parent / "config.json"]
    if path.parent.name == "checkpoints":
        candidates.append(path.parent.parent / "config.json")
    for candidate in candidates:
        if candidate.is_file():
            try:
                data = json.loads(candidate.read_text(encoding="utf-8-sig"))
            except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
                raise CheckpointError(
                    f"{candidate}: cannot read the run's config ({first_line(exc, with_type=False, limit=200)})"
                ) from None
            if not isinstance(data, dict):
                raise CheckpointError(f"{candidate}: expected a JSON object, got {type(data).__name__}")
            return data, candidate
    return None


def _run_window(path: Path) -> tuple[int | None, str]:
    """`window_size` from RoNIN's config.json for `path`, with where it came from."""
    found = ronin_run_config(path)
    if found is None or "window_size" not in found[0]:
        return None, ""
    value, source = found[0]["window_size"], found[1]
    if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= MAX_WINDOW:
        raise CheckpointError(f"{source}: window_size must be an integer in [2, {MAX_WINDOW}], got {value!r}")
    return value, f"window_size in {source}"


def _check_shapes_before_building(config: ModelConfig, form: str, state_dict: Mapping[str, torch.Tensor],
                                  path: Path) -> None:
    """Compare the tensors with the model the config describes, built on the `meta` device (no memory used).

    A config that claims more (or other) layers than the tensors hold is refused here, before a real model of
    that size is allocated.
    """
    with torch.device("meta"):
        skeleton = build_model(config, deploy=form == "deploy")
    _compare(skeleton.state_dict(), state_dict, path)


def _compare(expected: Mapping[str, torch.Tensor], state_dict: Mapping[str, torch.Tensor], path: Path) -> None:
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


def _load_strict(model: nn.Module, state_dict: Mapping[str, torch.Tensor], path: Path) -> None:
    _compare(model.state_dict(), state_dict, path)
    model.load_state_dict(state_dict, strict=True)


def _config_and_form(state_dict: dict[str, torch.Tensor], meta: dict[str, Any], path: Path,
                     window: int | None) -> tuple[ModelConfig, str]:
    """Our stored config, or one inferred from the tensors with the window from `window` or RoNIN's config.json."""
    if "config" in meta:
        try:
            config = config_from_dict(dict(meta["config"]))
        except (KeyError, ValueError, TypeError) as exc:
            raise CheckpointError(f"{path}: unusable config ({first_line(exc, with_type=False, limit=200)})") from None
        if window is not None and window != config.window:
            raise CheckpointError(f"{path}: its config says window {config.window}; --window {window} contradicts it")
        return config, meta.get("form") or _infer(state_dict, path, config.window, "its config")[1]
    source = "--window"
    if window is None:
        window, source = _run_window(path)
    return _infer(state_dict, path, window, source)


def _infer(state_dict: Mapping[str, torch.Tensor], path: Path, window: int | None,
           source: str) -> tuple[ModelConfig, str]:
    try:
        return infer_config(state_dict, window=window, window_source=source or "--window")
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None


def load_checkpoint(path: str | os.PathLike | None = None, *, window: int | None = None) -> Checkpoint:
    """Load a checkpoint (ours, RoNIN's, or a bare/wrapped state_dict) strictly, weights only.

    With no path, the bundled demo checkpoint. `window` gives the window length of a checkpoint without our
    config (RoNIN's `config.json` beside it or above `checkpoints/` is read otherwise). Raises
    CheckpointError with a one-line message.
    """
    path = Path(path) if path is not None else bundled_checkpoint()
    if window is not None and (isinstance(window, bool) or not 2 <= int(window) <= MAX_WINDOW):
        raise CheckpointError(f"--window must be in [2, {MAX_WINDOW}], got {window}")
    obj = _read(path)
    state_dict, meta = _unwrap(obj, path)
    try:
        state_dict = strip_prefixes(state_dict)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    problems = tensor_problems(state_dict)
    if problems:
        raise CheckpointError(f"{path}: {'; '.join(problems)}")
    config, form = _config_and_form(state_dict, meta, path, window)
    if form not in ("train", "deploy"):
        raise CheckpointError(f"{path}: unknown form {form!r}")
    _check_shapes_before_building(config, form, state_dict, path)
    model = build_model(config, deploy=form == "deploy")
    _load_strict(model, state_dict, path)
    return Checkpoint(
        model=model.eval(), config=config, form=form, path=path, sha256=file_sha256(path),
        provenance=dict(meta.get("provenance", {})) if isinstance(meta.get("provenance"), Mapping) else {},
    )


def save_checkpoint(
    path: str | os.PathLike, model: nn.Module, *, provenance: Mapping[str, Any] | None = None
) -> Path:
    """Write our format (config, state_dict, form, provenance) atomically; returns the path.

    The weights are also under RoNIN's key `model_state_dict` (one dict, stored once), so RoNIN's own
    `network.load_state_dict(torch.load(f)['model_state_dict'])` reads what this project writes.
    """
    config = getattr(model, "config", None)
    if not isinstance(config, (TinyIOConfig, RResNetConfig)):
        raise TypeError("save_checkpoint needs a tinyio_export network (with a .config)")
    state_dict = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    problems = tensor_problems(state_dict)
    if problems:  # never write a checkpoint the loader would refuse
        raise CheckpointError(f"{path}: not written: the model has {'; '.join(problems)}")
    payload = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "arch": config.arch,
        "config": config_to_dict(config),
        "form": "deploy" if is_deploy_form(model) else "train",
        "state_dict": state_dict,
        # RoNIN's test path reads `torch.load(f)['model_state_dict']`; the same dict, so stored once
        "model_state_dict": state_dict,
        "provenance": {
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "tinyio_export": __version__,
            "torch": str(torch.__version__),
            **dict(provenance or {}),
        },
    }
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))
