"""The data an export reads besides the checkpoint: calibration and held-out RoNIN-layout sequences."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from tinyio_runtime.ronin import SequenceFormatError, load_sequences

from ..data.bundled import bundled_sequences_dir
from .errors import ExportInputError


def load_sequences_for(folder: Path, what: str) -> list:
    """RoNIN-layout sequences of `folder`; unusable data is an ExportInputError naming `what` it was for."""
    try:
        return load_sequences(folder)
    except (FileNotFoundError, SequenceFormatError, ImportError) as exc:
        raise ExportInputError(f"{what} data {folder}: {exc}") from None


def heldout_folder(heldout_dir: Any) -> Path:
    """The held-out data: the given folder, else the bundled synthetic held-out split."""
    return Path(heldout_dir) if heldout_dir is not None else bundled_sequences_dir("heldout")


def calibration_folder(calib_dir: Any) -> Path:
    """The calibration data: the given folder, else the bundled synthetic calibration split."""
    return Path(calib_dir) if calib_dir is not None else bundled_sequences_dir("calib")
