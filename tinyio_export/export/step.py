"""What a format's write function is given (`formats.Format.write`): the export's options and a `FormatContext`,
the part of the export job's state it may use (`context.ExportContext` is the one implementation)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from ..forms import GraphForm


@dataclass
class ExportOptions:
    """What the precision formats need beyond the model: calibration and held-out data, the ATE criterion."""

    calib_windows: Any = None  # float32 (N, 6, window) or None
    calib_path: Path | None = None
    ate_fn: Callable[[Path], float] | None = None
    heldout_dir: Any = None
    latency_runs: int = 300
    max_excluded: int | None = 64


class FormatContext(Protocol):
    """The export job's state and helpers a write function uses."""

    staging: Path  # the folder being written
    work: Path  # scratch files, removed at the end
    deploy: Any  # the deploy-form model (eval)
    ref_x: np.ndarray  # the reference inputs every file is checked on
    meta: dict[str, dict[str, str]]  # `tinyio.*` metadata per precision

    def path(self, name: str) -> Path: ...  # where format `name` is staged
    def slot(self, name: str) -> dict[str, Any]: ...  # its fixed manifest fields
    def source(self, name: str) -> GraphForm: ...  # the graph it is made from
    def operator_config_path(self) -> Path: ...
    def built(self, name: str) -> Path: ...  # a base artifact's file; raises when its export failed
    def traced(self) -> tuple[Any, list[str]]: ...  # the deploy model traced once, with warnings
    def reference(self, x: np.ndarray) -> np.ndarray: ...  # the checkpoint's model on x
    def check(self, name: str) -> dict: ...  # max diffs of the staged file on the reference inputs
    def fixed_check(self, name: str) -> tuple[dict, dict]: ...  # the same, judged by its precision's bound
    def search_windows(self, opts: ExportOptions) -> tuple[np.ndarray, np.ndarray]: ...
    def say(self, message: str) -> None: ...
    def keep(self, key: str, path: Path) -> None: ...  # a private copy for verify (`export.fresh`)
