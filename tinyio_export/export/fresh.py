"""Artifacts derived from a checkpoint in this process, kept aside for `verify` to compare an export folder with.

`verify` recomputes what it can from the checkpoint (docs/ci.md): it exports each deterministic format afresh and
compares the folder's file with it. An export in the same process (`deploy`: export, then verify; a test session)
has just made those files from the same checkpoint, so it keeps a private copy of each (never a link: a file
changed in the folder afterwards must not change the copy), keyed by the checkpoint's sha256 and config; verify
then compares with the copy instead of exporting again, and keeps what it exports itself the same way. Nothing here
is read from an export folder. The copies live in one temporary folder, removed when the process exits.

Keys: the format name (`onnx`, `int8`, ...) or a source graph (`source:cpu-int8` ...). A search-dependent format
(int8, fp16, litert-int8) may have several files per checkpoint (different calibration data or criteria): all
are kept, and `recall` returns every one.
"""
from __future__ import annotations

import atexit
import hashlib
import json
import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any

from ..util.files import artifact_sha256

_LOCK = threading.Lock()
_ROOT: list[Path] = []
_KEPT: dict[tuple[str, str], list[Path]] = {}


def checkpoint_key(ckpt: Any) -> str | None:
    """What the kept copies of a loaded checkpoint are filed under: its file's sha256 and its config (the same
    RoNIN file read with another --window is another model)."""
    if not getattr(ckpt, "sha256", None):
        return None
    from ..nets import config_to_dict

    config = json.dumps(config_to_dict(ckpt.config), sort_keys=True, default=str)
    return f"{ckpt.sha256}-{hashlib.sha256(config.encode()).hexdigest()[:16]}"


def _root() -> Path:
    if not _ROOT:
        folder = Path(tempfile.mkdtemp(prefix="tinyio-export-derived-"))
        atexit.register(shutil.rmtree, folder, True)
        _ROOT.append(folder)
    return _ROOT[0]


def remember(checkpoint: str | None, key: str, path: str | os.PathLike) -> Path | None:
    """Keep a private copy of `path` (a file or a package directory) as `key` of the checkpoint (its
    `checkpoint_key`); returns the copy (None without a key). The same content is kept once."""
    if not checkpoint:
        return None
    checkpoint_sha256 = checkpoint
    path = Path(path)
    with _LOCK:
        digest = artifact_sha256(path)
        kept = _KEPT.setdefault((checkpoint_sha256, key), [])
        for copy in kept:
            if artifact_sha256(copy) == digest:
                return copy
        target = _root() / checkpoint_sha256[:16] / key.replace(":", "_") / f"{len(kept)}" / path.name
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.is_dir():
            shutil.copytree(path, target, symlinks=True)
        else:
            shutil.copyfile(path, target)
        kept.append(target)
        return target


def recall(checkpoint: str | None, key: str) -> list[Path]:
    """Every copy kept as `key` of the checkpoint (its `checkpoint_key`; oldest first; empty when none)."""
    with _LOCK:
        return list(_KEPT.get((checkpoint or "", key), []))


def forget() -> None:
    """Drop every copy (a test that wants verify to export afresh)."""
    with _LOCK:
        _KEPT.clear()
