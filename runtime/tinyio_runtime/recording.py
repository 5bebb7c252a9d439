"""The recording type every reader returns (RoNIN folders, CSV, Android sensor logs, Sensor Logger and phyphox
exports) and their one error."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np


class RecordingError(ValueError):
    """An input recording cannot be used (missing, unreadable, wrong format)."""


@dataclass
class Recording:
    """An IMU recording ready for :class:`~tinyio_runtime.reckoner.DeadReckoner`.

    ``t`` (N,) s; ``gyro``, ``accel`` (N,3) device frame (Android's conventions: rad/s, m/s^2 with
    gravity, +g up at rest); ``game_rv`` (N,4) (w,x,y,z) device -> world, or None when the recording has no
    orientation sensor (``meta["orientation"]`` names the source used, None when there is none;
    :func:`tinyio_runtime.orientation.resolve_orientation` fills it); ``rotor`` (4,) or None (identity);
    ``gt_t`` (G,), ``gt_xy`` (G,2) ground truth or None; ``gt_kind`` says what the ground truth is:
    ``"dense"`` (a position at every frame: ATE/RTE/PDE) or ``"waypoints"``
    (sparse marked positions in a map frame: :func:`metrics.waypoint_metrics`).
    ``meta``: reader-specific facts worth reporting (Android logs: the
    orientation sensor used, lines per type, ...).
    """

    name: str
    path: Path
    kind: str  # "ronin", "csv", "android", "sensorlogger" or "phyphox"
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    game_rv: Optional[np.ndarray]
    rotor: Optional[np.ndarray] = None
    gt_t: Optional[np.ndarray] = None
    gt_xy: Optional[np.ndarray] = None
    malformed_rows: int = 0
    gt_kind: str = "dense"
    meta: dict = field(default_factory=dict)
    dropped_nonfinite: int = 0  # frames the reader dropped (RoNIN .hdf5); the reckoner counts the CSV's own

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def has_gt(self) -> bool:
        return self.gt_t is not None and self.gt_t.shape[0] >= 2

    @property
    def duration(self) -> float:
        ft = self.t[np.isfinite(self.t)]
        return float(ft.max() - ft.min()) if ft.size else 0.0
