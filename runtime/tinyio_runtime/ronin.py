"""Reader (and writer) for RoNIN sequence folders.

A sequence folder holds ``data.hdf5`` and ``info.json``, read the way
RoNIN's ``GlobSpeedSequence`` reads them (with the game rotation vector as
the orientation source, as in RoNIN's test mode):

* ``gyro  = synced/gyro_uncalib - info["imu_init_gyro_bias"]``
* ``accel = info["imu_acce_scale"] * (synced/acce - info["imu_acce_bias"])``
  (gravity kept)
* ``init_rotor = pose/tango_ori[0] * info["start_calibration"] * conj(synced/game_rv[0])``
  (computed on frame 0, *before* cutting at ``start_frame``)
* ``features = [ori gyro ori*, ori accel ori*]`` with ``ori = init_rotor * game_rv``
* everything is then cut at ``info.get("start_frame", 0)``.

A frame holding a non-finite value (in any dataset) is dropped and counted in
:attr:`RoninSequence.dropped_nonfinite`, the rule the CSV reader and the
reckoner follow; a recording is refused only when fewer than two frames are
left. Sequences without the ``pose`` group (RoNIN's IMU-only recordings) load
with ``require_gt=False``: no ground truth, and the init rotor is the identity
(the game rotation vector's own world frame). The sample rate is read from
``synced/time`` (:mod:`tinyio_runtime.timebase`); :func:`conform_rate` resamples
a sequence at another rate onto the model's grid with the runtime's resampler,
and :func:`load_sequences` does so by default.

Quaternions are ``(w, x, y, z)``. ``h5py`` is imported lazily (install the
``hdf5`` extra); nothing else beyond numpy is needed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from . import frames, timebase

__all__ = [
    "SequenceFormatError",
    "RoninSequence",
    "load_sequence",
    "conform_rate",
    "resample_sequence",
    "list_sequences",
    "load_sequences",
    "window_starts",
    "make_windows",
    "write_sequence",
    "DATA_FILE",
    "INFO_FILE",
]

DATA_FILE = "data.hdf5"
INFO_FILE = "info.json"

# dataset name -> trailing shape (None means 1-D (N,))
_IMU_DATASETS = {
    "synced/time": None,
    "synced/gyro_uncalib": 3,
    "synced/acce": 3,
    "synced/game_rv": 4,
}
_POSE_DATASETS = {
    "pose/tango_pos": 3,
    "pose/tango_ori": 4,
}
_DATASETS = {**_IMU_DATASETS, **_POSE_DATASETS}
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_INFO_KEYS = ("imu_init_gyro_bias", "imu_acce_scale", "imu_acce_bias", "start_calibration")


class SequenceFormatError(ValueError):
    """A RoNIN sequence folder is missing something or holds invalid values.

    The message names the file and the field, e.g.
    ``".../data.hdf5: synced/gyro_uncalib has shape (10, 2), expected (N, 3)"``.
    """


def _require_h5py():
    try:
        import h5py  # noqa: PLC0415  (lazy on purpose: optional dependency)
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "reading/writing RoNIN .hdf5 sequences needs h5py; "
            "install it with `pip install h5py` or `pip install 'tinyio-runtime[hdf5]'`"
        ) from e
    return h5py


@dataclass
class RoninSequence:
    """One RoNIN sequence, already cut at ``start_frame``.

    ``ts`` (N,) seconds; ``gyro``/``accel`` (N, 3) calibrated, device frame;
    ``game_rv`` (N, 4); ``gt_pos`` (N, 3) ground-truth (Tango) positions;
    ``init_rotor`` (4,); ``features`` (N, 6) float64 global frame
    ``[gyro xyz, accel xyz]``. Extras: ``info`` (the info.json dict),
    ``orientations`` (N, 4) = ``init_rotor * game_rv``, ``gt_ori`` (N, 4)
    Tango orientation. ``gt_pos``/``gt_ori`` are None for an IMU-only
    sequence. ``dropped_nonfinite``: frames dropped for a non-finite value;
    ``resampled_from_hz``: the measured input rate when :func:`conform_rate`
    resampled the sequence (None when it is the recording's own frames).
    """

    name: str
    path: Path
    ts: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    game_rv: np.ndarray
    gt_pos: Optional[np.ndarray]
    init_rotor: np.ndarray
    features: np.ndarray
    info: dict = field(default_factory=dict)
    orientations: Optional[np.ndarray] = None
    gt_ori: Optional[np.ndarray] = None
    dropped_nonfinite: int = 0
    resampled_from_hz: Optional[float] = None

    def __len__(self) -> int:
        return int(self.ts.shape[0])

    @property
    def n_frames(self) -> int:
        return int(self.ts.shape[0])

    @property
    def duration(self) -> float:
        return float(self.ts[-1] - self.ts[0])

    @property
    def has_gt(self) -> bool:
        """True when the sequence has ground-truth positions (a ``pose`` group)."""
        return self.gt_pos is not None

    @property
    def rate_hz(self) -> float:
        """The sample rate of ``ts`` (median step), as measured, not assumed."""
        return timebase.estimate_rate_hz(self.ts)

    def targets(self, window: int = 200) -> np.ndarray:
        """Ground-truth xy velocity over ``window`` frames, ``(N - window, 2)`` float64.

        ``targets[j] = (gt_pos[j + w] - gt_pos[j]) / (ts[j + w] - ts[j])``, xy
        only (RoNIN ``glob_v`` with ``interval = window``).
        """
        w = int(window)
        if self.gt_pos is None:
            raise ValueError(f"{self.name}: no ground truth (an IMU-only sequence without a pose group)")
        if not 1 <= w < self.n_frames:
            raise ValueError(f"window must be in [1, {self.n_frames - 1}], got {window}")
        dt = (self.ts[w:] - self.ts[:-w])[:, None]
        return (self.gt_pos[w:, :2] - self.gt_pos[:-w, :2]) / dt


# --------------------------------------------------------------------------- validation


def _check_array(fname, key, arr, width, n=None):
    """Validate one array; ``fname`` is the file named in the error."""
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SequenceFormatError(f"{fname}: {key} is not numeric ({e})") from None
    if width is None:
        if a.ndim == 2 and a.shape[1] == 1:
            a = a[:, 0]
        if a.ndim != 1:
            raise SequenceFormatError(f"{fname}: {key} has shape {a.shape}, expected (N,)")
    elif a.ndim != 2 or a.shape[1] != width:
        raise SequenceFormatError(f"{fname}: {key} has shape {a.shape}, expected (N, {width})")
    if n is not None and a.shape[0] != n:
        raise SequenceFormatError(
            f"{fname}: {key} has {a.shape[0]} rows, expected N = {n} (the length of synced/time)"
        )
    return a


def _finite_rows(a: np.ndarray) -> np.ndarray:
    return np.isfinite(a) if a.ndim == 1 else np.isfinite(a).all(axis=1)


def _check_quats(fname, key, q):
    norms = np.linalg.norm(q, axis=1)
    bad = (norms < 0.5) | (norms > 1.5)
    if bad.any():
        row = int(np.argmax(bad))
        raise SequenceFormatError(
            f"{fname}: {key} row {row} has norm {norms[row]:.3g}, expected unit quaternions (w, x, y, z)"
        )


def _info_vector(fname, info, key, sizes):
    if key not in info:
        raise SequenceFormatError(f"{fname}: missing key {key!r}")
    try:
        v = np.asarray(info[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise SequenceFormatError(f"{fname}: {key} is not numeric: {info[key]!r}") from None
    if v.size not in sizes or v.ndim > 1:
        raise SequenceFormatError(
            f"{fname}: {key} has shape {v.shape}, expected "
            + " or ".join("a scalar" if s == 1 else f"({s},)" for s in sizes)
        )
    if not np.all(np.isfinite(v)):
        raise SequenceFormatError(f"{fname}: {key} has non-finite values")
    return v.reshape(-1) if v.size > 1 else v.reshape(())


def _start_frame(info_file, info: dict, n: int) -> int:
    sf = info.get("start_frame", 0)
    if isinstance(sf, bool) or not isinstance(sf, (int, float)) or not math.isfinite(sf) or sf != int(sf):
        raise SequenceFormatError(f"{info_file}: start_frame must be an integer, got {sf!r}")
    sf = int(sf)
    if not 0 <= sf <= n - 2:
        raise SequenceFormatError(f"{info_file}: start_frame = {sf} out of range for N = {n} frames")
    return sf


def _validate(data_file, info_file, arrays: dict, info: dict):
    """Check everything; return (arrays as float64 with non-finite frames dropped, parsed info fields).

    ``arrays`` holds the ``synced`` datasets and, unless the sequence is IMU-only, the ``pose`` ones.
    ``parsed["dropped_nonfinite"]`` counts the dropped frames; ``parsed["start_frame"]`` is the cut in
    the kept frames (the same frame as info.json's ``start_frame`` in the file's frames).
    """
    out = {}
    ts = _check_array(data_file, "synced/time", arrays["synced/time"], None)
    n = ts.shape[0]
    if n < 2:
        raise SequenceFormatError(f"{data_file}: synced/time has {n} samples, expected at least 2")
    out["synced/time"] = ts
    keys = [k for k in _DATASETS if k in arrays]
    for key in keys:
        if key != "synced/time":
            out[key] = _check_array(data_file, key, arrays[key], _DATASETS[key], n)
    keep = np.ones(n, bool)
    for key in keys:
        keep &= _finite_rows(out[key])
    kept = int(np.count_nonzero(keep))
    if kept < 2:
        raise SequenceFormatError(
            f"{data_file}: only {kept} of {n} frames hold finite values in every dataset (need at least 2)")
    if kept < n:
        out = {key: a[keep] for key, a in out.items()}
    ts = out["synced/time"]
    dt = np.diff(ts)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise SequenceFormatError(
            f"{data_file}: synced/time is not strictly increasing "
            f"(t[{k}] = {ts[k]!r}, t[{k + 1}] = {ts[k + 1]!r})"
        )
    problem = timebase.time_unit_problem(ts)
    if problem:
        raise SequenceFormatError(f"{data_file}: synced/time: {problem}")
    _check_quats(data_file, "synced/game_rv", out["synced/game_rv"])
    if "pose/tango_ori" in out:
        _check_quats(data_file, "pose/tango_ori", out["pose/tango_ori"])

    if not isinstance(info, dict):
        raise SequenceFormatError(f"{info_file}: expected a JSON object, got {type(info).__name__}")
    parsed = {
        "imu_init_gyro_bias": _info_vector(info_file, info, "imu_init_gyro_bias", (3,)),
        "imu_acce_scale": _info_vector(info_file, info, "imu_acce_scale", (1, 3)),
        "imu_acce_bias": _info_vector(info_file, info, "imu_acce_bias", (1, 3)),
        "start_calibration": _info_vector(info_file, info, "start_calibration", (4,)),
    }
    if np.linalg.norm(parsed["start_calibration"]) < 1e-6:
        raise SequenceFormatError(f"{info_file}: start_calibration is a zero quaternion")
    sf = _start_frame(info_file, info, n)
    # start_frame counts the file's frames; in the kept frames the cut is after the kept ones before it
    parsed["start_frame"] = int(np.count_nonzero(keep[:sf]))
    if kept - parsed["start_frame"] < 2:
        raise SequenceFormatError(
            f"{data_file}: fewer than 2 finite frames after start_frame = {sf} ({kept} of {n} finite in all)")
    parsed["dropped_nonfinite"] = n - kept
    return out, parsed


# --------------------------------------------------------------------------- reading


def _resolve_folder(path) -> Path:
    p = Path(path)
    if p.name in (DATA_FILE, INFO_FILE) and p.is_file():
        p = p.parent
    return p


def _read_info(info_file: Path) -> dict:
    if not info_file.is_file():
        raise SequenceFormatError(f"{info_file}: no such file")
    try:
        with open(info_file, encoding="utf-8-sig") as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise SequenceFormatError(
            f"{info_file}: cannot read JSON ({str(e).splitlines()[0] if str(e) else e!r})"
        ) from None


def _read_hdf5(data_file: Path, require_gt: bool) -> dict:
    """The datasets of ``data_file``; the ``pose`` ones only when the file has a ``pose`` group."""
    if not data_file.is_file():
        raise SequenceFormatError(f"{data_file}: no such file")
    h5py = _require_h5py()
    arrays = {}
    try:
        f = h5py.File(data_file, "r")
    except OSError as e:
        raise SequenceFormatError(f"{data_file}: not an HDF5 file or unreadable ({str(e).splitlines()[0]})") from None
    with f:
        wanted = dict(_IMU_DATASETS)
        if "pose" in f or require_gt:
            wanted.update(_POSE_DATASETS)
        for key in wanted:
            group = key.split("/")[0]
            if group not in f:
                hint = " (an IMU-only sequence: no ground truth)" if group == "pose" else ""
                raise SequenceFormatError(f"{data_file}: missing group {group!r} (needed for {key}){hint}")
            if key not in f:
                raise SequenceFormatError(f"{data_file}: missing dataset {key}")
            obj = f[key]
            if not isinstance(obj, h5py.Dataset):
                raise SequenceFormatError(f"{data_file}: {key} is not a dataset")
            try:
                arrays[key] = np.array(obj[()])
            except (OSError, TypeError, ValueError) as e:
                raise SequenceFormatError(f"{data_file}: cannot read {key} ({str(e).splitlines()[0]})") from None
    return arrays


def load_sequence(path, *, require_gt: bool = True) -> RoninSequence:
    """Load one sequence folder (or its ``data.hdf5``/``info.json`` path).

    Reads everything into memory, validates, then builds the
    :class:`RoninSequence`; raises :class:`SequenceFormatError` naming the
    file and field on any problem. ``require_gt=False`` also accepts a
    sequence without the ``pose`` group (no ground truth; identity init rotor).
    Non-finite frames are dropped and counted (see the module docstring).
    """
    folder = _resolve_folder(path)
    data_file = folder / DATA_FILE
    info_file = folder / INFO_FILE
    if not folder.is_dir():
        given = Path(path)
        if given.suffix.lower() in (".hdf5", ".h5", ".json") and not given.exists():
            raise SequenceFormatError(f"{given}: no such file")
        what = "not a sequence folder" if given.exists() else "no such file or directory"
        raise SequenceFormatError(f"{folder}: {what}")
    info = _read_info(info_file)
    raw = _read_hdf5(data_file, require_gt)
    arr, p = _validate(data_file, info_file, raw, info)

    ts = arr["synced/time"]
    gyro = arr["synced/gyro_uncalib"] - p["imu_init_gyro_bias"]
    accel = p["imu_acce_scale"] * (arr["synced/acce"] - p["imu_acce_bias"])
    game_rv = arr["synced/game_rv"]
    tango_pos = arr.get("pose/tango_pos")
    tango_ori = arr.get("pose/tango_ori")
    if tango_ori is not None:
        init_rotor = frames.ronin_init_rotor(tango_ori[0], p["start_calibration"], game_rv[0])
    else:  # no Tango orientation to align with: the game rotation vector's own (gravity-aligned) frame
        init_rotor = _IDENTITY.copy()
    features = frames.to_global_frame(init_rotor, game_rv, gyro, accel)
    orientations = frames.quat_mul(init_rotor, game_rv)

    s = p["start_frame"]
    return RoninSequence(
        name=folder.resolve().name,
        path=folder,
        ts=ts[s:].copy(),
        gyro=gyro[s:].copy(),
        accel=accel[s:].copy(),
        game_rv=game_rv[s:].copy(),
        gt_pos=tango_pos[s:].copy() if tango_pos is not None else None,
        init_rotor=init_rotor,
        features=features[s:].copy(),
        info=dict(info),
        orientations=orientations[s:].copy(),
        gt_ori=tango_ori[s:].copy() if tango_ori is not None else None,
        dropped_nonfinite=p["dropped_nonfinite"],
    )


def resample_sequence(seq: RoninSequence, rate_hz: float) -> RoninSequence:
    """``seq`` on a uniform grid at ``rate_hz`` from its first frame (the runtime's :class:`StreamResampler`).

    Calibrated gyro / accel and the ground-truth positions are interpolated linearly, game_rv and the
    Tango orientation by slerp, on the same grid; the features are recomputed from the resampled
    values with the sequence's init rotor. ``resampled_from_hz`` keeps the measured input rate.
    """
    from .resample import StreamResampler  # noqa: PLC0415 (keeps `ronin` importable on its own)

    t, gyro, accel, game_rv = StreamResampler(rate_hz).push_many(seq.ts, seq.gyro, seq.accel, seq.game_rv)
    gt_pos = gt_ori = None
    if seq.gt_pos is not None:
        ori = seq.gt_ori if seq.gt_ori is not None else np.tile(_IDENTITY, (seq.n_frames, 1))
        _, gt_pos, _, gt_ori = StreamResampler(rate_hz).push_many(
            seq.ts, seq.gt_pos, np.zeros((seq.n_frames, 3)), ori)
        gt_ori = gt_ori if seq.gt_ori is not None else None
    return dataclasses.replace(
        seq, ts=t, gyro=gyro, accel=accel, game_rv=game_rv, gt_pos=gt_pos, gt_ori=gt_ori,
        features=frames.to_global_frame(seq.init_rotor, game_rv, gyro, accel),
        orientations=frames.quat_mul(seq.init_rotor, game_rv),
        resampled_from_hz=float(seq.rate_hz),
    )


def conform_rate(seq: RoninSequence, rate_hz: float = timebase.DEFAULT_RATE_HZ) -> RoninSequence:
    """``seq`` itself when its timestamps are at ``rate_hz`` (within 2 %, frame for frame as RoNIN), else
    :func:`resample_sequence` onto ``rate_hz``."""
    if timebase.is_at_rate(seq.ts, rate_hz):
        return seq
    return resample_sequence(seq, rate_hz)


def list_sequences(root) -> list:
    """``[root]`` if ``root`` is a sequence folder, else its sorted subfolders holding ``data.hdf5``.

    Hidden folders (``.seq_000.tmp-*`` of an interrupted write, anything starting with ``.``) are never sequences.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such directory")
    if (root / DATA_FILE).is_file():
        return [root]
    return sorted(p for p in root.iterdir() if not p.name.startswith(".") and p.is_dir() and (p / DATA_FILE).is_file())


def load_sequences(root, rate_hz: Optional[float] = timebase.DEFAULT_RATE_HZ) -> list:
    """Load every sequence of :func:`list_sequences`; ``FileNotFoundError`` if there are none.

    Each is brought to ``rate_hz`` with :func:`conform_rate` (its own frames when it is at that rate,
    resampled otherwise); ``rate_hz=None`` keeps every sequence as recorded.
    """
    paths = list_sequences(root)
    if not paths:
        raise FileNotFoundError(f"{root}: no RoNIN sequence folders (with {DATA_FILE}) found")
    seqs = [load_sequence(p) for p in paths]
    return seqs if rate_hz is None else [conform_rate(s, rate_hz) for s in seqs]


# --------------------------------------------------------------------------- windows


def window_starts(n_frames: int, window: int = 200, step: int = 10) -> np.ndarray:
    """Window start frames as RoNIN's StridedSequenceDataset: ``range(0, n_frames - window, step)``.

    (The target of window ``j`` needs frame ``j + window``, hence
    ``n_frames - window`` targets.) Returns int64 ``(M,)``, possibly empty.
    """
    if int(window) < 1 or int(step) < 1:
        raise ValueError("window and step must be >= 1")
    return np.arange(0, max(int(n_frames) - int(window), 0), int(step), dtype=np.int64)


def make_windows(seq: RoninSequence, window: int = 200, step: int = 10):
    """Network inputs and targets for a sequence.

    Returns ``X`` float32 ``(M, 6, window)`` (channels first: global-frame
    gyro xyz, accel xyz), ``y`` float32 ``(M, 2)`` = ``seq.targets(window)[starts]``
    and ``starts`` int64 ``(M,)`` from :func:`window_starts`.
    """
    window = int(window)
    starts = window_starts(seq.n_frames, window, step)
    if starts.size == 0:
        return (
            np.zeros((0, 6, window), np.float32),
            np.zeros((0, 2), np.float32),
            starts,
        )
    view = np.lib.stride_tricks.sliding_window_view(seq.features, window, axis=0)  # (N-w+1, 6, w)
    X = np.ascontiguousarray(view[starts], dtype=np.float32)
    y = seq.targets(window)[starts].astype(np.float32)
    return X, y, starts


# --------------------------------------------------------------------------- writing


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_sequence(path, *, ts, gyro_uncalib, acce, game_rv, tango_pos, tango_ori, info: dict,
                   validate: bool = True) -> Path:
    """Write a sequence folder in RoNIN's layout (``data.hdf5`` + ``info.json``), atomically.

    Files are written to a temporary sibling folder which is then renamed to
    ``path`` (an existing folder at ``path`` is replaced). With
    ``validate=True`` (default) the data are checked as :func:`load_sequence`
    would, raising :class:`SequenceFormatError` before anything is written;
    ``validate=False`` writes whatever it is given (for tests of broken
    files). Returns ``Path(path)``.
    """
    h5py = _require_h5py()
    path = Path(path)
    arrays = {
        "synced/time": ts,
        "synced/gyro_uncalib": gyro_uncalib,
        "synced/acce": acce,
        "synced/game_rv": game_rv,
        "pose/tango_pos": tango_pos,
        "pose/tango_ori": tango_ori,
    }
    info = dict(info)
    if validate:
        _validate(path / DATA_FILE, path / INFO_FILE, arrays, info)
    path.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:12]
    tmp = path.parent / f".{path.name}.tmp-{tag}"
    old = path.parent / f".{path.name}.old-{tag}"
    tmp.mkdir()
    try:
        with h5py.File(tmp / DATA_FILE, "w") as f:
            for key, a in arrays.items():
                f.create_dataset(key, data=np.asarray(a))
        with open(tmp / INFO_FILE, "w", encoding="utf-8") as f:
            json.dump(info, f, indent=2, default=_json_default, allow_nan=not validate)
            f.write("\n")
        if path.exists():
            os.rename(path, old)
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old.exists() and not path.exists():
            os.rename(old, path)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return path
