"""Training and validation windows from any mix of data folders: RoNIN-layout sequences (dense ground
truth, real or simulated) and waypoint-annotated phone logs, each labelled its own way, mixed in one set."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from tinyio_runtime.android import find_android_logs
from tinyio_runtime.io import RecordingError
from tinyio_runtime.ronin import conform_rate, list_sequences, load_sequence

from ..console import Progress, info
from .waypoints import WaypointWalk, load_walk, waypoint_window_set
from .windows import WindowSet, concat_window_sets, window_set


class DataSourceError(ValueError):
    """A data folder holds nothing to train on."""


@dataclass
class Sources:
    """What was found in the data folders: RoNIN sequences and waypoint walks, and what was skipped."""

    sequences: list = field(default_factory=list)
    walks: list[WaypointWalk] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (path, reason)

    def __len__(self) -> int:
        return len(self.sequences) + len(self.walks)

    def split_last(self, fraction: float = 0.1) -> tuple[Sources, Sources]:
        """Hold out the last ``fraction`` (at least one) of the sequences and of the walks, each kind apart."""
        def cut(items: list) -> int:
            return len(items) - max(1, int(len(items) * fraction)) if len(items) >= 2 else len(items)
        ns, nw = cut(self.sequences), cut(self.walks)
        return (Sources(self.sequences[:ns], self.walks[:nw]), Sources(self.sequences[ns:], self.walks[nw:]))


def find_sources(paths: list[str | os.PathLike], rate_hz: float = 200.0, progress: bool | None = None) -> Sources:
    """Read every RoNIN sequence folder and every Android log below ``paths``, at the model's ``rate_hz``
    (sequences recorded at another rate are resampled, and said so). Unusable walks and IMU-only sequences
    are skipped with their reason; a path with nothing usable raises :class:`DataSourceError`."""
    found = Sources()
    for root in map(Path, paths):
        if not root.exists():
            raise DataSourceError(f"{root}: no such file or directory")
        seq_dirs = list_sequences(root) if root.is_dir() else []
        logs = find_android_logs(root)
        if not seq_dirs and not logs:
            raise DataSourceError(f"{root}: no RoNIN sequence folders and no Android sensor logs found")
        usable_before = len(found)
        last_reason = "IMU-only sequences (no pose group, no targets)"
        for folder in seq_dirs:
            seq = load_sequence(folder, require_gt=False)
            if not seq.has_gt:
                info(f"{seq.name}: left out of training: an IMU-only sequence (no pose group, no targets)")
                continue
            seq = conform_rate(seq, rate_hz)
            if seq.resampled_from_hz is not None:
                info(f"{seq.name}: recorded at {seq.resampled_from_hz:.4g} Hz, resampled to {rate_hz:g} Hz")
            found.sequences.append(seq)
        bar = Progress(len(logs), f"reading {root.name}", enabled=progress)
        for path in logs:
            try:
                found.walks.append(load_walk(path, rate_hz, group=str(path.parent)))
            except RecordingError as exc:
                found.skipped.append((str(path), str(exc)))
                last_reason = str(exc)
            bar.update(1)
        bar.close()
        if len(found) == usable_before:
            raise DataSourceError(f"{root}: nothing to train on ({last_reason})")
    return found


def windows_of(sources: Sources, window: int = 200, step: int = 10, rate_hz: float = 200.0) -> WindowSet:
    """One WindowSet over the sequences (RoNIN targets) and the walks (waypoint targets)."""
    sets = []
    if sources.sequences:
        sets.append(window_set(sources.sequences, window, step))
    if sources.walks:
        sets.append(waypoint_window_set(sources.walks, window, step, rate_hz))
    if not sets or not sum(len(s) for s in sets):
        raise DataSourceError("no complete training window in the data")
    return concat_window_sets(sets)
