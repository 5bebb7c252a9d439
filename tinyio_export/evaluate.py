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
from tinyio_runtime.model import META_RATE, ModelMetadataError, load_session, read_model_info, run_windows
from tinyio_runtime.ronin import (
    DATA_FILE,
    INFO_FILE,
    RoninSequence,
    SequenceFormatError,
    conform_rate,
    list_sequences,
    load_sequence,
    make_windows,
    window_starts,
)
from tinyio_runtime.timebase import DEFAULT_RATE_HZ

from .checkpoint import load_checkpoint
from .util.runs import run_torch

Predictor = Callable[[np.ndarray], np.ndarray]  # (M, 6, window) float32 -> (M, 2) velocities


class EvaluateInputError(Exception):
    """A model or data folder evaluate cannot use; the message is one line."""


def torch_predictor(model: Any, batch_size: int = 512) -> Predictor:
    """Run a torch model (eval mode, no grad) in batches (`util.runs.run_torch`)."""
    model.eval()

    def predict(x: np.ndarray) -> np.ndarray:
        return run_torch(model, x, batch=batch_size)

    return predict


def onnx_predictor(path: str | os.PathLike, threads: int = 1, step: int = 10) -> tuple[Predictor, int, float]:
    """Run an exported .onnx/.ort file on ONNX Runtime (fixed-batch files are chunked).

    Returns the predictor with the model's window and sample rate (its metadata, else its input's fixed time
    axis at 200 Hz). A file ONNX Runtime cannot load, or a model without TinyIO's contract
    (``[batch, 6, window] -> [batch, 2]``), raises EvaluateInputError.
    """

    try:
        session = load_session(str(path), threads=threads)
        meta = session.get_modelmeta().custom_metadata_map or {}
        info = read_model_info(session, step=step, sample_rate_hz=None if META_RATE in meta else DEFAULT_RATE_HZ)
    except (ValueError, ModelMetadataError) as exc:
        raise EvaluateInputError(f"{path}: {exc}".splitlines()[0]) from None
    out_shape = list(session.get_outputs()[0].shape)
    if len(out_shape) != 2 or (isinstance(out_shape[1], int) and out_shape[1] != 2):
        raise EvaluateInputError(f"{path}: model output has shape {out_shape}, expected [batch, 2] velocities")

    def predict(x: np.ndarray) -> np.ndarray:
        try:
            return np.asarray(run_windows(session, x, info), dtype=np.float64)
        except Exception as exc:  # onnxruntime's own error types: the model does not run on these windows
            raise EvaluateInputError(f"{path}: the model fails on windows {x.shape} ({exc})".splitlines()[0]) from None

    return predict, info.window, info.sample_rate_hz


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
    *, keep_trajectories: bool = False, rate_hz: float = DEFAULT_RATE_HZ,
) -> dict[str, Any]:
    """ATE, RTE, PDE per sequence and their mean.

    The sequences' frames are at `rate_hz` (see `load_evaluation_sequences`); RTE's window is one minute of
    them (RoNIN's 12000 frames at 200 Hz).
    """
    frames_per_minute = int(round(60 * float(rate_hz)))
    rows = []
    for seq in sequences:
        pos = predict_trajectory(predict, seq, window, step)
        row = {"sequence": seq.name, "frames": len(seq.ts),
               **trajectory_metrics(pos, seq.gt_pos[:, :2], frames_per_minute=frames_per_minute)}
        if seq.resampled_from_hz is not None:
            row["resampled_from_hz"] = float(seq.resampled_from_hz)
        if keep_trajectories:
            row["trajectory"] = pos
        rows.append(row)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("ate", "rte", "pde")} if rows else {}
    return {"sequences": rows, "mean": mean, "trajectory_convention": "ronin", "frames_per_minute": frames_per_minute}


def load_evaluation_sequences(root: str | os.PathLike, window: int, step: int,
                              rate_hz: float = DEFAULT_RATE_HZ) -> tuple[list[RoninSequence], list[dict[str, str]]]:
    """The sequences of `root` that can be scored, at `rate_hz`, and the others with the reason each is skipped.

    Skipped, not fatal: an unreadable or corrupt sequence, an IMU-only one (no ground truth), one shorter than
    two windows at the model's rate, a folder with info.json but no data.hdf5. A missing `root` raises
    EvaluateInputError.
    """

    try:
        paths = list_sequences(root)
    except FileNotFoundError as exc:
        raise EvaluateInputError(str(exc)) from None
    root = Path(root)
    skipped = [{"sequence": p.name, "reason": f"no {DATA_FILE}"} for p in sorted(root.iterdir())
               if p.is_dir() and (p / INFO_FILE).is_file() and not (p / DATA_FILE).is_file()] if root.is_dir() else []
    if not paths and not skipped:
        raise EvaluateInputError(f"{root}: no RoNIN sequence folders (with {DATA_FILE}) found")
    sequences = []
    for folder in paths:
        try:
            seq = load_sequence(folder, require_gt=False)
        except SequenceFormatError as exc:
            skipped.append({"sequence": folder.name, "reason": str(exc).splitlines()[0]})
            continue
        if not seq.has_gt:
            skipped.append({"sequence": seq.name, "reason": "IMU-only sequence (no pose group): no ground truth"})
            continue
        seq = conform_rate(seq, rate_hz)
        if window_starts(seq.n_frames, window, step).shape[0] < 2:
            skipped.append({"sequence": seq.name, "reason": f"too short: {seq.n_frames} frames at {rate_hz:g} Hz, "
                                                            f"fewer than two windows of {window} every {step}"})
            continue
        sequences.append(seq)
    return sequences, skipped


def predictor_for(path: str | os.PathLike | None, threads: int = 1, *, step: int = 10,
                  window: int | None = None) -> tuple[Predictor, str, int, float]:
    """A predictor for a checkpoint (.pt/.pth, default: bundled) or an exported .onnx/.ort file.

    Returns (predictor, source, window, sample rate in Hz): the model's own window and rate, so the data are
    windowed and resampled to what the model was trained on. `window` is for checkpoints without our config;
    `threads` sets ONNX Runtime's intra-op threads, or torch's for a checkpoint.
    """
    if path is not None and Path(path).suffix in (".onnx", ".ort"):
        if not Path(path).is_file():
            raise FileNotFoundError(2, "No such file", str(path))
        predict, model_window, rate = onnx_predictor(path, threads, step)
        if window is not None and window != model_window:
            raise EvaluateInputError(f"{path}: the model's window is {model_window}; --window {window} contradicts it")
        return predict, str(path), model_window, rate
    import torch

    ckpt = load_checkpoint(path, window=window)
    torch.set_num_threads(threads)  # --threads for torch too: on a shared 2-core CPU one thread is the fastest
    return torch_predictor(ckpt.model), str(ckpt.path), int(ckpt.config.window), DEFAULT_RATE_HZ
