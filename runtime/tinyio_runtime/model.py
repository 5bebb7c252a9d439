"""Loading an exported TinyIO ONNX model and running it on ONNX Runtime.

The exported model takes ``imu`` float32 ``[batch, 6, window]`` (gyro xyz rad/s,
accel xyz m/s^2 incl. gravity, gravity-aligned frame) and returns ``velocity``
float32 ``[batch, 2]`` (m/s, xy).  Its ONNX ``metadata_props`` carry the
window, step, sample rate, channel order and frame (``tinyio.*`` keys).

Only the standard library, numpy and onnxruntime are used here; a ``.tflite`` path opens the LiteRT backend
(:mod:`tinyio_runtime.litert`, which imports ai_edge_litert only then).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
import onnxruntime as ort

EXPECTED_CHANNELS: Tuple[str, ...] = (
    "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z",
)
EXPECTED_FRAME = "gravity_aligned_game_rv"

META_WINDOW = "tinyio.window"
META_STEP = "tinyio.step"
META_RATE = "tinyio.sample_rate_hz"
META_CHANNELS = "tinyio.channels"
META_FRAME = "tinyio.frame"

# Bounds on what metadata (or the caller) may claim, checked before anything is allocated. The reckoner keeps
# up to 32 windows of 6 float32 channels (its batch) plus a ring; at MAX_WINDOW that is 50 MB. Inertial
# odometry windows are 1-4 s (200-800 samples at 200 Hz): 65536 samples is 5.5 minutes at 200 Hz, far past
# any, while window=3e6 would take gigabytes before the first sample.
MAX_WINDOW = 65536
MAX_RATE_HZ = 20000.0  # no phone IMU delivers more (they top out near 6.4 kHz)


class ModelMetadataError(ValueError):
    """The model lacks (or has inconsistent) metadata needed to run it."""


@dataclass(frozen=True)
class ModelInfo:
    """What the runtime needs to know about an exported model."""

    window: int
    step: int
    sample_rate_hz: float
    channels: Tuple[str, ...]
    frame: str
    batch: Optional[int]  # fixed batch size, or None for a dynamic batch axis
    input_name: str
    output_name: str
    version: Optional[str] = None
    source_sha256: Optional[str] = None
    units: Optional[Dict[str, Any]] = None
    config: Optional[Dict[str, Any]] = None
    metadata: Dict[str, str] = field(default_factory=dict)

    @property
    def fixed_batch(self) -> bool:
        return self.batch is not None

    @property
    def step_seconds(self) -> float:
        return self.step / self.sample_rate_hz

    @property
    def window_seconds(self) -> float:
        return self.window / self.sample_rate_hz


def session_options(threads: int = 1, *, optimize: bool = True) -> ort.SessionOptions:
    """The options of every session this project opens: ``threads`` intra-op threads, one inter-op thread,
    sequential execution, errors only in the log; ``optimize=False`` runs the graph as written (no fusions)."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    if not optimize:
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    return so


def load_session(path, providers: Optional[Sequence] = None, threads: int = 1) -> ort.InferenceSession:
    """Open ``path`` as an ONNX Runtime session (a ``.tflite`` file: a LiteRT one with the same interface,
    ``providers`` ignored).

    ``threads`` sets the intra-op thread count (inter-op is always 1, sequential
    execution); ``providers`` defaults to ``["CPUExecutionProvider"]``.
    Raises ``FileNotFoundError`` if the file does not exist and ``ValueError``
    if ONNX Runtime cannot load it.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"model file not found: {path}")
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    if path.endswith(".tflite"):
        from .litert import LiteRTSession

        try:
            return LiteRTSession(path, threads)  # type: ignore[return-value]
        except ImportError:
            raise
        except Exception as exc:
            raise ValueError(f"cannot load LiteRT model {path}: {exc}".splitlines()[0]) from exc
    so = session_options(threads)
    if providers is None:
        providers = ["CPUExecutionProvider"]
    try:
        return ort.InferenceSession(path, sess_options=so, providers=list(providers))
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ValueError(f"cannot load ONNX model {path}: {exc}".splitlines()[0]) from exc


def _static_dim(d) -> Optional[int]:
    return int(d) if isinstance(d, (int, np.integer)) and int(d) > 0 else None


def _parse_json(s: Optional[str]):
    if s is None:
        return None
    try:
        return json.loads(s)
    except ValueError:
        return None


def _integer(value) -> int:
    """An integer from metadata text or an argument: "200", "200.0" and "3e6" alike; ValueError otherwise."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    number = float(value)
    if not np.isfinite(number) or number != int(number):
        raise ValueError(f"{value!r} is not an integer")
    return int(number)


def read_model_info(
    session: ort.InferenceSession,
    *,
    window: Optional[int] = None,
    step: Optional[int] = None,
    sample_rate_hz: Optional[float] = None,
) -> ModelInfo:
    """Read :class:`ModelInfo` from the session's metadata; explicit arguments override.

    ``window`` falls back to the input's static time dimension.  ``step`` and
    ``sample_rate_hz`` must come from metadata or arguments, otherwise
    :class:`ModelMetadataError` is raised.  A model whose metadata declares a
    channel order or frame other than the one this runtime produces is refused.
    """
    meta = dict(session.get_modelmeta().custom_metadata_map or {})
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1 or len(outputs) < 1:
        raise ModelMetadataError(
            f"expected a model with one input and one output, got {len(inputs)} inputs, {len(outputs)} outputs")
    inp, out = inputs[0], outputs[0]
    shape = list(inp.shape)
    if len(shape) != 3:
        raise ModelMetadataError(f"model input {inp.name!r} has shape {shape}, expected [batch, 6, window]")
    if _static_dim(shape[1]) not in (None, 6):
        raise ModelMetadataError(f"model input {inp.name!r} has {shape[1]} channels, expected 6")
    if inp.type != "tensor(float)":
        raise ModelMetadataError(f"model input {inp.name!r} is {inp.type}, expected tensor(float)")
    batch = _static_dim(shape[0])
    shape_window = _static_dim(shape[2])

    def _num(key, value, conv):
        if value is not None:
            try:
                return conv(value)
            except (TypeError, ValueError):
                raise ModelMetadataError(f"{key.split('.')[-1]}={value!r} is not a number") from None
        if key in meta:
            try:
                return conv(meta[key])
            except ValueError:
                raise ModelMetadataError(f"metadata {key}={meta[key]!r} is not a number") from None
        return None

    w = _num(META_WINDOW, window, _integer)
    if w is None:
        w = shape_window
    st = _num(META_STEP, step, _integer)
    rate = _num(META_RATE, sample_rate_hz, float)
    missing = [name for name, v in (("window", w), ("step", st), ("sample_rate_hz", rate)) if v is None]
    if missing:
        raise ModelMetadataError(
            "model has no TinyIO metadata for " + ", ".join(missing)
            + " (keys tinyio.window / tinyio.step / tinyio.sample_rate_hz); "
            "pass them explicitly, e.g. DeadReckoner(model, window=200, step=10, sample_rate_hz=200)")
    if not 2 <= w <= MAX_WINDOW:
        raise ModelMetadataError(
            f"window={w} is out of bounds [2, {MAX_WINDOW}] samples (the reckoner allocates a batch of windows; "
            f"{MAX_WINDOW} samples is 5.5 min at 200 Hz, inertial odometry uses 1-4 s)")
    if not 1 <= st <= w:
        raise ModelMetadataError(
            f"step={st} must be in [1, window={w}] (a step longer than the window skips samples unseen)")
    if not (rate > 0 and np.isfinite(rate) and rate <= MAX_RATE_HZ):
        raise ModelMetadataError(f"sample_rate_hz={rate} must be in (0, {MAX_RATE_HZ:g}]")
    if shape_window is not None and shape_window != w:
        raise ModelMetadataError(f"window={w} but the model input has a fixed time dimension of {shape_window}")

    if META_CHANNELS in meta:
        channels = tuple(c.strip() for c in meta[META_CHANNELS].split(","))
        if channels != EXPECTED_CHANNELS:
            raise ModelMetadataError(
                f"model expects channels {','.join(channels)}; this runtime produces {','.join(EXPECTED_CHANNELS)}")
    else:
        channels = EXPECTED_CHANNELS
    frame = meta.get(META_FRAME, EXPECTED_FRAME)
    if frame != EXPECTED_FRAME:
        raise ModelMetadataError(f"model expects input frame {frame!r}; this runtime produces {EXPECTED_FRAME!r}")

    return ModelInfo(
        window=w, step=st, sample_rate_hz=rate, channels=channels, frame=frame, batch=batch,
        input_name=inp.name, output_name=out.name,
        version=meta.get("tinyio.version"), source_sha256=meta.get("tinyio.source_sha256"),
        units=_parse_json(meta.get("tinyio.units")), config=_parse_json(meta.get("tinyio.config")),
        metadata=meta,
    )


def run_windows(session: ort.InferenceSession, X, info: Optional[ModelInfo] = None,
                max_batch: Optional[int] = None, min_batch: int = 1) -> np.ndarray:
    """Run the model on windows ``X`` ``(M, 6, window)``; returns velocities ``(M, 2)`` float32.

    With a dynamic batch axis all windows go in one call (or in chunks of
    ``max_batch``); a call with fewer than ``min_batch`` windows is zero-padded
    to ``min_batch`` (ONNX Runtime's CPU ReduceMean/ReduceSum over the channel
    axis sums in a different order for batch 1 than for batch >= 2, so
    ``min_batch=2`` makes every window see the batched kernels).  A fixed-batch
    model (e.g. the mobile variant, batch 1) is called in chunks of its batch
    size, the last chunk zero-padded.
    """
    if info is None:
        inp = session.get_inputs()[0]
        in_name, out_name, batch = inp.name, session.get_outputs()[0].name, _static_dim(inp.shape[0])
    else:
        in_name, out_name, batch = info.input_name, info.output_name, info.batch
    X = np.ascontiguousarray(X, dtype=np.float32)
    if X.ndim != 3 or X.shape[1] != 6:
        raise ValueError(f"windows must have shape (M, 6, window), got {X.shape}")
    M = X.shape[0]
    if M == 0:
        return np.zeros((0, 2), np.float32)
    if batch is not None:
        chunk = pad_to = batch
    else:
        chunk = max(int(max_batch) if max_batch else M, int(min_batch), 1)
        pad_to = max(int(min_batch), 1)
    if chunk >= M and M >= pad_to and (batch is None or batch == M):
        return np.asarray(session.run([out_name], {in_name: X})[0], np.float32).reshape(M, 2)
    out = np.empty((M, 2), np.float32)
    for i in range(0, M, chunk):
        xb = X[i:i + chunk]
        n = xb.shape[0]
        if n < pad_to:
            pad = np.zeros((pad_to,) + X.shape[1:], np.float32)
            pad[:n] = xb
            xb = pad
        out[i:i + n] = np.asarray(session.run([out_name], {in_name: xb})[0], np.float32).reshape(-1, 2)[:n]
    return out
