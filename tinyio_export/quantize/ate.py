"""The int8 searches' acceptance criterion: the mean ATE of a model file on held-out sequences."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from tinyio_runtime.metrics import ate, ronin_trajectory
from tinyio_runtime.ronin import make_windows

from ..data.check_windows import WINDOW_STEP
from ..util.runners import Runner, file_runner

AteFn = Callable[[Path], float]


def default_ate_fn(sequences: Sequence[Any], window: int = 200, step: int = WINDOW_STEP,
                   runner: Callable[[Path], Runner] = file_runner) -> AteFn:
    """ate_fn(path): mean ATE (m) over `sequences` of the file run by `runner(path)` (default: by the file's
    suffix, so one criterion judges an `.onnx` on ONNX Runtime, 1 thread, and a `.tflite` on LiteRT).

    Windows by tinyio_runtime.ronin.make_windows(seq, window, step); positions by RoNIN's
    reconstruction (tinyio_runtime.metrics.ronin_trajectory from the first ground-truth position);
    ATE against the ground-truth xy (tinyio_runtime.metrics.ate).
    """

    prepared = []
    for seq in sequences:
        x, _, starts = make_windows(seq, window, step)
        if len(starts) >= 2:
            prepared.append((seq, x, starts))
    if not prepared:
        raise ValueError("no held-out sequence is long enough for two windows")

    def ate_fn(path: Path) -> float:
        run = runner(Path(path))
        values = []
        for seq, x, starts in prepared:
            pos = ronin_trajectory(seq.ts, starts, run(x), seq.gt_pos[0, :2])
            values.append(ate(pos, seq.gt_pos[:, :2]))
        return float(np.mean(values))

    ate_fn.description = (f"mean ATE over {len(prepared)} held-out sequences "  # type: ignore[attr-defined]
                          f"({', '.join(s.name for s, _, _ in prepared)}), window {window}, step {step}")
    return ate_fn
