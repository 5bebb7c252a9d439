"""The bundled synthetic data: fixed simulator seeds, generated once into a cache folder.

Shipping the sequences themselves would put tens of MB of HDF5 in the repository; the simulator is
deterministic for a seed, so the seeds are what we bundle. TINYIO_CACHE_DIR overrides the cache folder.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .simulate import SIMULATOR_VERSION, simulate_dataset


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
    """The folder of the split's RoNIN-layout sequences, simulated on first use (a few seconds)."""
    target = bundled_split_path(split)
    s = SPLITS[split]
    if (target / ".complete").is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        simulate_dataset(tmp, sequences=s.sequences, minutes=s.minutes, seed=s.seed)
        (tmp / ".complete").write_text("ok\n")
        if target.exists():  # an incomplete earlier attempt
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target
