"""Training and validation windows from any mix of data folders: RoNIN-layout sequences (dense ground
truth, real or simulated) and waypoint-annotated phone logs, each labelled its own way, mixed in one set."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from tinyio_runtime.android import find_android_logs
from tinyio_runtime.io import RecordingError
from tinyio_runtime.ronin import list_sequences, load_sequence

from ..console import Progress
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
    """Read every RoNIN sequence folder and every Android log below ``paths``; unusable walks are skipped
    (with their reason), a path with nothing usable raises :class:`DataSourceError`."""
    found = Sources()
    for root in map(Path, paths):
        if not root.exists():
            raise DataSourceError(f"{root}: no such file or directory")
        seq_dirs = list_sequences(root) if root.is_dir() else []
        logs = find_android_logs(root)
        if not seq_dirs and not logs:
            raise DataSourceError(f"{root}: no RoNIN sequence folders and no Android sensor logs found")
        found.sequences += [load_sequence(d) for d in seq_dirs]
        walks_before = len(found.walks)
        bar = Progress(len(logs), f"reading {root.name}", enabled=progress)
        for path in logs:
            try:
                found.walks.append(load_walk(path, rate_hz, group=str(path.parent)))
            except RecordingError as exc:
                found.skipped.append((str(path), str(exc)))
            bar.update(1)
        bar.close()
        if not seq_dirs and len(found.walks) == walks_before:
            raise DataSourceError(f"{root}: none of its {len(logs)} logs is usable ({found.skipped[-1][1]})")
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
