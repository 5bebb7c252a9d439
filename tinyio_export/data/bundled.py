"""The bundled synthetic data: fixed simulator seeds, generated once into a cache folder.

Shipping the sequences themselves would put tens of MB of HDF5 in the repository; the simulator is
deterministic for a seed, so the seeds are what we bundle. TINYIO_CACHE_DIR overrides the cache folder.

A cached split is used only when it is what was simulated: its `.complete` marker holds the sha256 of every file
written, checked on first use in a process. A changed, truncated or missing file (a corrupt `data.hdf5`) is
simulated again, saying so on stderr; when that cannot be done (a read-only cache) the error names the folder
to delete. A marker of an earlier version (no hashes) is upgraded once its files read as HDF5.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .simulate import SIMULATOR_VERSION, simulate_dataset

MARKER = ".complete"


@dataclass(frozen=True)
class SimSplit:
    seed: int
    sequences: int
    minutes: float


# The demo checkpoint was trained on TRAIN (validation: VAL); HELDOUT is never seen in training and
# is what the model card, `deploy` and `verify` report; CALIB feeds int8 calibration.
SPLITS: dict[str, SimSplit] = {
    "train": SimSplit(seed=1000, sequences=24, minutes=4.0),
    "val": SimSplit(seed=2000, sequences=3, minutes=3.0),
    "heldout": SimSplit(seed=3000, sequences=4, minutes=3.0),
    "calib": SimSplit(seed=4000, sequences=2, minutes=2.0),
}


def cache_dir() -> Path:
    env = os.environ.get("TINYIO_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "tinyio-export"


def bundled_split_path(split: str = "heldout") -> Path:
    """Where the split's sequences are cached (nothing is simulated: see `bundled_sequences_dir`)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}")
    s = SPLITS[split]
    return cache_dir() / f"sim-v{SIMULATOR_VERSION}-{split}-seed{s.seed}-n{s.sequences}-m{s.minutes:g}"


def bundled_sequences_dir(split: str = "heldout") -> Path:
    """The folder of the split's RoNIN-layout sequences, simulated on first use (a few seconds), and again when the
    cached files are not those that were simulated (module docstring). OSError naming the fix when neither works."""
    target = bundled_split_path(split)
    problem = _cache_problem(target)
    if problem is None:
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target.parent / f".{target.name}.lock", "a+") as lock:  # one simulation at a time per split
            fcntl.flock(lock, fcntl.LOCK_EX)
            problem = _cache_problem(target)  # another process may have rebuilt it meanwhile
            if problem is not None:
                if target.exists():
                    print(f"tinyio-export: the cached bundled {split} data {target} is unusable ({problem}); "
                          "simulating it again", file=sys.stderr)
                _simulate_into(target, SPLITS[split])
    except OSError as exc:
        raise OSError(f"the cached bundled {split} data {target} is unusable ({problem}) and cannot be simulated "
                      f"again ({exc.strerror or exc}); delete {target} (or set TINYIO_CACHE_DIR to a writable "
                      "folder) and run again") from None
    return target


_VERIFIED: dict[str, tuple] = {}  # folder -> the (name, size, mtime) of its files when their hashes were checked


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(MARKER))


def _signature(folder: Path) -> tuple:
    return tuple((p.relative_to(folder).as_posix(), p.stat().st_size, p.stat().st_mtime_ns) for p in _files(folder))


def _hashes(folder: Path) -> dict[str, str]:
    out = {}
    for path in _files(folder):
        digest = hashlib.sha256()
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(1 << 20), b""):
                digest.update(chunk)
        out[path.relative_to(folder).as_posix()] = digest.hexdigest()
    return out


def _cache_problem(target: Path) -> str | None:
    """Why the cached split `target` cannot be used as it is (None: it can), checked once per process."""
    marker = target / MARKER
    if not marker.is_file():
        return "not simulated yet" if not target.exists() else "incomplete (no .complete marker)"
    try:
        signature = _signature(target)
        if _VERIFIED.get(str(target)) == signature:
            return None
        text = marker.read_text(encoding="utf-8")
        recorded = json.loads(text)["files"] if text.lstrip().startswith("{") else None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"unreadable ({exc})"
    if recorded is None:  # an earlier version's marker: the files must read as HDF5, then their hashes are kept
        problem = _unreadable_hdf5(target)
        if problem is not None:
            return problem
        try:
            _write_marker(target)
        except OSError:  # a read-only cache: usable as it is, its marker stays the old one
            pass
    else:
        found = _hashes(target)
        changed = sorted(set(recorded) ^ set(found) | {k for k in recorded if found.get(k) != recorded[k]})
        if changed:
            return f"{', '.join(changed[:3])} changed since it was simulated"
    _VERIFIED[str(target)] = _signature(target)
    return None


def _unreadable_hdf5(target: Path) -> str | None:
    import h5py

    for path in sorted(target.rglob("*.hdf5")):
        try:
            with h5py.File(path, "r") as handle:
                list(handle.keys())
        except (OSError, ValueError) as exc:
            return f"{path.relative_to(target)} is not a readable HDF5 file ({str(exc).splitlines()[0][:120]})"
    return None


def _write_marker(folder: Path) -> None:
    tmp = folder / f"{MARKER}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps({"simulator_version": SIMULATOR_VERSION, "files": _hashes(folder)}, indent=1) + "\n")
    os.replace(tmp, folder / MARKER)


def _simulate_into(target: Path, split: SimSplit) -> None:
    """Simulate `split` into a temporary folder, mark it with its files' hashes, and swap it in for `target`."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    old = target.parent / f".{target.name}.old-{os.getpid()}"
    try:
        simulate_dataset(tmp, sequences=split.sequences, minutes=split.minutes, seed=split.seed)
        _write_marker(tmp)
        if target.exists():  # a corrupt or incomplete earlier copy: moved aside first, so readers never see half
            os.replace(target, old)
        os.replace(tmp, target)
    finally:
        for leftover in (tmp, old):
            if leftover.exists():
                shutil.rmtree(leftover, ignore_errors=True)
    _VERIFIED.pop(str(target), None)
