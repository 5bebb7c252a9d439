"""Trajectory evaluation of any velocity predictor (torch model, ONNX file, baseline) on RoNIN sequences.

Trajectories use RoNIN's reconstruction (`tinyio_runtime.metrics.ronin_trajectory`: windows every `step`
frames, velocities integrated at the mean window spacing and interpolated to every frame), so ATE, RTE
and PDE are comparable with RoNIN's and the paper's tables.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from tinyio_runtime.metrics import ronin_trajectory, trajectory_metrics
from tinyio_runtime.ronin import RoninSequence, make_windows

Predictor = Callable[[np.ndarray], np.ndarray]  # (M, 6, window) float32 -> (M, 2) velocities


def torch_predictor(model: Any, batch_size: int = 512) -> Predictor:
    """Run a torch model (eval mode, no grad) in batches."""
    import torch

    model.eval()

    def predict(x: np.ndarray) -> np.ndarray:
        out = []
        with torch.no_grad():
            for start in range(0, len(x), batch_size):
                out.append(model(torch.from_numpy(np.ascontiguousarray(x[start:start + batch_size]))).numpy())
        return np.concatenate(out) if out else np.zeros((0, 2), np.float32)

    return predict


def onnx_predictor(path: str | os.PathLike, threads: int = 1) -> Predictor:
    """Run an exported .onnx/.ort file on ONNX Runtime (fixed-batch files are chunked)."""
    from tinyio_runtime.model import load_session, run_windows

    session = load_session(str(path), threads=threads)
    return lambda x: np.asarray(run_windows(session, x), dtype=np.float64)


def zero_velocity(x: np.ndarray) -> np.ndarray:
    """The zero-velocity baseline: the walker never moves."""
    return np.zeros((len(x), 2))


def predict_trajectory(predict: Predictor, seq: RoninSequence, window: int = 200, step: int = 10) -> np.ndarray:
    """(N, 2) positions at every frame of `seq`, RoNIN's reconstruction from the predicted velocities."""
    x, _, starts = make_windows(seq, window, step)
    velocities = np.asarray(predict(x), dtype=np.float64)
    return ronin_trajectory(seq.ts, starts, velocities, seq.gt_pos[0, :2])


def evaluate_sequences(
    predict: Predictor, sequences: Sequence[RoninSequence], window: int = 200, step: int = 10,
    *, keep_trajectories: bool = False,
) -> dict[str, Any]:
    """ATE, RTE, PDE per sequence and their mean."""
    rows = []
    for seq in sequences:
        pos = predict_trajectory(predict, seq, window, step)
        row = {"sequence": seq.name, "frames": len(seq.ts), **trajectory_metrics(pos, seq.gt_pos[:, :2])}
        if keep_trajectories:
            row["trajectory"] = pos
        rows.append(row)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("ate", "rte", "pde")} if rows else {}
    return {"sequences": rows, "mean": mean, "trajectory_convention": "ronin"}


def predictor_for(path: str | os.PathLike | None, threads: int = 1) -> tuple[Predictor, str]:
    """A predictor for a checkpoint (.pt/.pth, default: bundled) or an exported .onnx/.ort file."""
    if path is not None and Path(path).suffix in (".onnx", ".ort"):
        if not Path(path).is_file():
            raise FileNotFoundError(2, "No such file", str(path))
        return onnx_predictor(path, threads), str(path)
    from .checkpoint import load_checkpoint

    ckpt = load_checkpoint(path)
    return torch_predictor(ckpt.model), str(ckpt.path)
