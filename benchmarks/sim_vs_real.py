#!/usr/bin/env python
"""Put the simulator's signals beside real phone walks, in the same gravity-aligned frame, at 50 Hz.

    python benchmarks/sim_vs_real.py REAL_DIR [--walks 100] [--seed 0] [--sim-sequences 12]
                                     [--sim-minutes 3] [--out-plot sim_vs_real.png] [--json F.json]
                                     [--simulator simulate.py]

``REAL_DIR`` holds Android sensor logs with waypoints (the Indoor Location Competition 2.0 text format,
``**/*.txt.gz``; read with :func:`tinyio_runtime.io.read_recording`). ``--walks`` of them (a seeded sample,
all of them if fewer) are compared with ``--sim-sequences`` simulated sequences (placements cycling
hand / pocket / bag; the real surveyors held the phone in hand, so the table shows the simulated hand
sequences beside all placements).

Both sides are cut into the same kind of window: the real walks at their waypoints (speed = straight
displacement between consecutive waypoints / time, ~5 s apart), the simulated sequences into 5 s windows
(speed = straight displacement of the ground-truth torso / 5 s, the same definition). Signals are the
model's features ``[gyro xyz, accel xyz]`` rotated into the gravity-aligned frame: the real ones resampled
by the runtime onto a 50 Hz grid (:func:`tinyio_runtime.reckoner.model_features`), the simulated ones read
by :func:`tinyio_runtime.ronin.load_sequence` at 200 Hz and brought to 50 Hz by a 4-sample mean and
decimation (a phone's sensor averages inside its output period). Per window:

* step frequency: the dominant peak of the vertical acceleration in 1-3 Hz (Hann, zero-padded FFT),
* horizontal acceleration RMS ``sqrt(var a_x + var a_y)`` and vertical acceleration std,
* yaw rate RMS (vertical gyro, about zero) and gyro RMS (all axes),
* mean spectra (Welch, 2.56 s Hann segments) of vertical / horizontal acceleration and gyro while walking,
* gyro noise at standstill: per-axis std over the quietest 1 s of each sequence (accelerometer std,
  reported beside it, says whether that second was really still).

Walking windows are those with speed >= 0.5 m/s. Prints a table (median and interquartile range) and
writes one PNG with the panels. Needs numpy, matplotlib, h5py and tinyio_runtime (no torch); the
simulator is imported from tinyio_export.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "runtime"))
sys.path.insert(0, str(ROOT))

from tinyio_runtime.io import read_recording  # noqa: E402
from tinyio_runtime.reckoner import model_features  # noqa: E402
from tinyio_runtime.ronin import load_sequence, write_sequence  # noqa: E402

RATE = 50.0  # Hz, the comparison rate (the real phone's)
G = 9.81
WALK_MIN = 0.5  # m/s, windows at least this fast count as walking
SIM_WINDOW_S = 5.0  # s, simulated windows (the real waypoint spacing)
MIN_SEG_S = 2.0  # s, shortest real waypoint segment used
WELCH_N = 128  # samples at 50 Hz (2.56 s)
SPEED_BINS = (0.5, 0.8, 1.1, 1.4, 1.8)
HIGH_HZ = 4.0  # Hz, above this: impacts, tremor, noise (the gait's fundamentals lie below)
WINDOW_KEYS = ("speed", "step_freq", "h_acc", "v_acc", "h_acc_hi", "v_acc_hi", "yaw_rate", "gyro_rms", "gyro_hi")


# --------------------------------------------------------------------------- per-window measures


def step_frequency(az: np.ndarray, rate: float = RATE, band=(1.0, 3.0)) -> float:
    """Dominant frequency (Hz) of ``az`` (detrended, Hann window, FFT zero-padded to 4096) inside ``band``."""
    x = (az - az.mean()) * np.hanning(az.shape[0])
    spec = np.abs(np.fft.rfft(x, 4096))
    f = np.fft.rfftfreq(4096, 1.0 / rate)
    sel = (f >= band[0]) & (f <= band[1])
    return float(f[sel][np.argmax(spec[sel])])


def high_pass(x: np.ndarray, cut: float = HIGH_HZ, rate: float = RATE) -> np.ndarray:
    """``x`` (n, k) without its mean and its content below ``cut`` Hz (FFT mask)."""
    X = np.fft.rfft(x - x.mean(axis=0), axis=0)
    X[np.fft.rfftfreq(x.shape[0], 1.0 / rate) <= cut] = 0.0
    return np.fft.irfft(X, x.shape[0], axis=0)


def window_measures(F: np.ndarray, speed: float) -> Dict[str, float]:
    """The per-window numbers of one 50 Hz gravity-aligned window ``F`` (n, 6) = [gyro xyz, accel xyz]."""
    g, a = F[:, :3], F[:, 3:]
    hp = high_pass(F)
    return {
        "h_acc_hi": float(np.sqrt(np.mean(np.sum(hp[:, 3:5] ** 2, axis=1)))),
        "v_acc_hi": float(np.sqrt(np.mean(hp[:, 5] ** 2))),
        "gyro_hi": float(np.sqrt(np.mean(np.sum(hp[:, :3] ** 2, axis=1)))),
        "speed": float(speed),
        "step_freq": step_frequency(a[:, 2]),
        "h_acc": float(np.sqrt(a[:, 0].var() + a[:, 1].var())),
        "v_acc": float(a[:, 2].std()),
        "yaw_rate": float(np.sqrt(np.mean(g[:, 2] ** 2))),
        "gyro_rms": float(np.sqrt(np.mean(np.sum(g**2, axis=1)))),
    }


def welch(x: np.ndarray, n: int = WELCH_N, rate: float = RATE) -> Optional[np.ndarray]:
    """Mean one-sided PSD (units^2/Hz) of ``x`` (m,) or summed over the columns of ``x`` (m, k); None if short."""
    x = x.reshape(x.shape[0], -1)
    if x.shape[0] < n:
        return None
    w = np.hanning(n)
    scale = 2.0 / (rate * np.sum(w**2))
    out, count = 0.0, 0
    for s in range(0, x.shape[0] - n + 1, n // 2):
        seg = x[s:s + n] - x[s:s + n].mean(axis=0)
        out = out + scale * np.sum(np.abs(np.fft.rfft(seg * w[:, None], axis=0)) ** 2, axis=1)
        count += 1
    return out / count


def quietest_second(F: np.ndarray, rate: float = RATE) -> Optional[Dict[str, float]]:
    """Gyro std (mean over axes) and accelerometer std (norm) over the 1 s window of least accel motion."""
    n = int(rate)
    if F.shape[0] < n:
        return None
    view = np.lib.stride_tricks.sliding_window_view(F, n, axis=0)[:: n // 5]  # (m, 6, n)
    acc_std = np.linalg.norm(view[:, 3:].std(axis=2), axis=1)
    i = int(np.argmin(acc_std))
    return {"gyro_std": float(view[i, :3].std(axis=1).mean()), "acc_std": float(acc_std[i])}


class Side:
    """The windows, spectra and standstill figures of one data source."""

    def __init__(self, name: str):
        self.name = name
        self.windows: List[Dict[str, float]] = []
        self.psd: Dict[str, list] = {"acc_v": [], "acc_h": [], "gyro": []}
        self.still: List[Dict[str, float]] = []
        self.sequences = 0
        self.seconds = 0.0

    def add(self, F: np.ndarray, segments, walking_spans) -> None:
        """Add one sequence: its 50 Hz features, ``(start, stop, speed)`` windows, and walking sample spans."""
        self.sequences += 1
        self.seconds += F.shape[0] / RATE
        for s, e, v in segments:
            self.windows.append(window_measures(F[s:e], v))
        for s, e in walking_spans:
            for key, cols in (("acc_v", [5]), ("acc_h", [3, 4]), ("gyro", [0, 1, 2])):
                p = welch(F[s:e, cols])
                if p is not None:
                    self.psd[key].append((p, e - s))
        q = quietest_second(F)
        if q is not None:
            self.still.append(q)

    def column(self, key: str, walking: bool = True) -> np.ndarray:
        """One per-window measure as an array (walking windows only by default)."""
        return np.array([w[key] for w in self.windows if (w["speed"] >= WALK_MIN or not walking)])

    def mean_psd(self, key: str) -> Optional[np.ndarray]:
        """Duration-weighted mean PSD over the walking spans."""
        parts = self.psd[key]
        if not parts:
            return None
        wts = np.array([n for _, n in parts], dtype=float)
        return np.sum([p * w for (p, _), w in zip(parts, wts)], axis=0) / wts.sum()


# --------------------------------------------------------------------------- loading


def load_real(folder: Path, walks: int, seed: int) -> Side:
    """The real walks: a seeded sample of ``walks`` logs under ``folder``, cut at their waypoints."""
    files = sorted(folder.rglob("*.txt.gz")) + sorted(folder.rglob("*.txt"))
    if not files:
        raise SystemExit(f"no *.txt.gz / *.txt sensor logs under {folder}")
    if walks < len(files):
        pick = np.random.default_rng(seed).choice(len(files), walks, replace=False)
        files = [files[i] for i in sorted(pick)]
    side = Side("real")
    for f in files:
        rec = read_recording(f)
        if not rec.has_gt:
            continue
        tg, F = model_features(rec, RATE)
        if F.shape[0] < RATE:
            continue
        segs, spans = [], []
        for i in range(rec.gt_t.shape[0] - 1):
            t0, t1 = rec.gt_t[i], rec.gt_t[i + 1]
            if t1 - t0 < MIN_SEG_S:
                continue
            s, e = np.searchsorted(tg, [t0, t1])
            if e - s < 0.9 * (t1 - t0) * RATE:  # a gap or outside the recording
                continue
            v = float(np.linalg.norm(rec.gt_xy[i + 1] - rec.gt_xy[i]) / (t1 - t0))
            segs.append((int(s), int(e), v))
        # walking span: from the first to the last waypoint segment that is walking, merged
        walk = [(s, e) for s, e, v in segs if v >= WALK_MIN]
        spans = _merge(walk)
        side.add(F, segs, spans)
    return side


def _merge(spans):
    out = []
    for s, e in sorted(spans):
        if out and s <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], e))
        else:
            out.append((s, e))
    return out


def to_50hz(x: np.ndarray, factor: int) -> np.ndarray:
    """Mean of each block of ``factor`` samples (the phone sensor's averaging), then one sample per block."""
    m = x.shape[0] // factor
    return x[: m * factor].reshape(m, factor, *x.shape[1:]).mean(axis=1)


def simulator_module(path: Optional[Path] = None):
    """``tinyio_export.data.simulate``, or the simulator in the file ``path`` (e.g. an earlier version)."""
    if path is None:
        from tinyio_export.data import simulate

        return simulate
    import importlib.util

    spec = importlib.util.spec_from_file_location("simulate_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_sim(sequences: int, minutes: float, seed: int, placements: Optional[Sequence[str]] = None, S=None):
    """Simulated sequences (seeds as :func:`simulate_dataset`), one :class:`Side` per placement and 'all'.

    ``S`` is the simulator module (default :func:`simulator_module`).
    """
    S = S if S is not None else simulator_module()

    sides = {p: Side(f"sim {p}") for p in S.PLACEMENTS}
    sides["all"] = Side("sim all")
    rate = 200.0
    factor = int(rate // RATE)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(sequences):
            placement = S.PLACEMENTS[(seed + i) % len(S.PLACEMENTS)]
            if placements and placement not in placements:
                continue
            sim = S.simulate_sequence(S.sequence_seed(seed, i), minutes, rate, placement=placement)
            seq = load_sequence(write_sequence(Path(tmp) / f"s{i}", info=sim["info"],
                                               **{k: sim[k] for k in S.SEQUENCE_KEYS}))
            F = to_50hz(seq.features, factor)
            pos = seq.gt_pos[: F.shape[0] * factor: factor, :2]
            speed_t = to_50hz(sim["truth"]["speed"], factor)
            w = int(SIM_WINDOW_S * RATE)
            segs = []
            for s in range(0, F.shape[0] - w + 1, w):
                e = s + w
                v = float(np.linalg.norm(pos[min(e, pos.shape[0] - 1)] - pos[s]) / SIM_WINDOW_S)
                segs.append((s, e, v))
            walking = speed_t >= WALK_MIN
            spans = _runs(walking)
            for key in (placement, "all"):
                sides[key].add(F, segs, spans)
    return sides


def _runs(mask: np.ndarray):
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


# --------------------------------------------------------------------------- summary, table, plot


def _q(x: np.ndarray, digits: int = 2) -> str:
    if x.size == 0:
        return "n/a"
    a, b, c = np.percentile(x, [25, 50, 75])
    return f"{b:.{digits}f} ({a:.{digits}f}-{c:.{digits}f})"


def _slope(x, y):
    if x.size < 3:
        return float("nan"), float("nan")
    A = np.stack([np.ones_like(x), x], axis=1)
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(c[0]), float(c[1])


def summarize(side: Side) -> Dict[str, object]:
    """The table's numbers for one side (medians and quartiles of walking windows, fits, standstill)."""
    sp = side.column("speed")
    out: Dict[str, object] = {
        "sequences": side.sequences,
        "minutes": side.seconds / 60.0,
        "windows": len(side.windows),
        "walking_fraction": float(np.mean([w["speed"] >= WALK_MIN for w in side.windows])) if side.windows else 0,
    }
    for key in WINDOW_KEYS:
        out[key] = _q(side.column(key))
    for key in ("step_freq", "h_acc", "v_acc"):
        a, b = _slope(sp, side.column(key))
        out[f"{key}_fit"] = f"{a:.2f} + {b:.2f} v"
    for lo, hi in zip(SPEED_BINS[:-1], SPEED_BINS[1:]):
        sel = (sp >= lo) & (sp < hi)
        out[f"h_acc@{lo:g}-{hi:g}"] = _q(side.column("h_acc")[sel]) + f" n={int(sel.sum())}"
    if side.still:
        out["still_gyro_std"] = _q(np.array([s["gyro_std"] for s in side.still]), 3)
        out["still_acc_std"] = _q(np.array([s["acc_std"] for s in side.still]), 3)
    return out


LABELS = [
    ("sequences", "sequences"),
    ("minutes", "minutes"),
    ("windows", "windows (real: waypoint segments >= 2 s; sim: 5 s)"),
    ("walking_fraction", "fraction of windows walking (>= 0.5 m/s)"),
    ("speed", "speed m/s (walking windows)"),
    ("step_freq", "step frequency Hz"),
    ("step_freq_fit", "step frequency vs speed (least squares)"),
    ("h_acc", "horizontal accel RMS m/s^2"),
    ("h_acc_fit", "horizontal accel RMS vs speed"),
] + [(f"h_acc@{lo:g}-{hi:g}", f"  horizontal accel RMS at {lo:g}-{hi:g} m/s")
     for lo, hi in zip(SPEED_BINS[:-1], SPEED_BINS[1:])] + [
    ("v_acc", "vertical accel std m/s^2"),
    ("v_acc_fit", "vertical accel std vs speed"),
    ("h_acc_hi", "horizontal accel above 4 Hz (RMS) m/s^2"),
    ("v_acc_hi", "vertical accel above 4 Hz (RMS) m/s^2"),
    ("yaw_rate", "yaw rate RMS rad/s"),
    ("gyro_rms", "gyro RMS rad/s (all axes)"),
    ("gyro_hi", "gyro above 4 Hz (RMS) rad/s"),
    ("still_gyro_std", "quietest 1 s per sequence: gyro std rad/s"),
    ("still_acc_std", "quietest 1 s per sequence: accel std m/s^2"),
]


def print_table(summaries: Dict[str, Dict[str, object]]) -> str:
    """A Markdown table, one column per side; returned and printed."""
    names = list(summaries)
    lines = ["| measure | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key, label in LABELS:
        cells = []
        for n in names:
            v = summaries[n].get(key, "n/a")
            cells.append(f"{v:.2f}" if isinstance(v, float) else str(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    text = "\n".join(lines)
    print(text)
    return text


def plot(sides: Dict[str, Side], path: Path, title: str) -> None:
    """One PNG, eight panels: speeds, step frequency / accelerations vs speed, spectra, yaw rate, standstill."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"real": "k", "sim hand": "tab:red", "sim all": "tab:blue"}
    fig, ax = plt.subplots(2, 4, figsize=(15, 7))
    ax = ax.ravel()
    freqs = np.fft.rfftfreq(WELCH_N, 1.0 / RATE)
    for name, side in sides.items():
        c = colors.get(name, None)
        sp_all = side.column("speed", walking=False)
        ax[0].hist(sp_all, bins=np.linspace(0, 2.2, 45), density=True, histtype="step", color=c, label=name)
        sp = side.column("speed")
        for k, key in ((1, "step_freq"), (2, "h_acc"), (3, "v_acc")):
            y = side.column(key)
            ax[k].scatter(sp, y, s=3, alpha=0.25, color=c)
            med = [np.median(y[(sp >= lo) & (sp < hi)]) if np.any((sp >= lo) & (sp < hi)) else np.nan
                   for lo, hi in zip(SPEED_BINS[:-1], SPEED_BINS[1:])]
            mids = 0.5 * (np.array(SPEED_BINS[:-1]) + np.array(SPEED_BINS[1:]))
            ax[k].plot(mids, med, "-o", color=c, label=name)
        for k, key in ((4, "acc_v"), (5, "acc_h"), (6, "gyro")):
            p = side.mean_psd(key)
            if p is not None:
                ax[k].semilogy(freqs, p, color=c, label=name)
        ax[7].hist(side.column("yaw_rate"), bins=np.linspace(0, 1.2, 41), density=True, histtype="step", color=c,
                   label=name)
    titles = ["speed (all windows)", "step frequency vs speed", "horizontal accel RMS vs speed",
              "vertical accel std vs speed", "PSD vertical accel, walking (50 Hz)",
              "PSD horizontal accel, walking (50 Hz)", "PSD gyro (sum of axes), walking (50 Hz)",
              "yaw rate RMS per window (walking)"]
    xl = ["m/s", "speed m/s", "speed m/s", "speed m/s", "Hz", "Hz", "Hz", "rad/s"]
    yl = ["density", "Hz", "m/s²", "m/s²", "(m/s²)²/Hz", "(m/s²)²/Hz", "(rad/s)²/Hz", "density"]
    for a, t, x, y in zip(ax, titles, xl, yl):
        a.set_title(t, fontsize=9)
        a.set_xlabel(x, fontsize=8)
        a.set_ylabel(y, fontsize=8)
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[1].set_ylim(0.8, 3.1)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)


def main(argv=None) -> int:
    """Command line: measure both sides, print the table, write the figure (and optionally JSON)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("real_dir", type=Path, help="folder of Android sensor logs with waypoints (*.txt.gz)")
    ap.add_argument("--walks", type=int, default=100, help="real walks to sample (seeded; default 100)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the real sample and of the simulated dataset")
    ap.add_argument("--sim-sequences", type=int, default=12, help="simulated sequences (default 12)")
    ap.add_argument("--sim-minutes", type=float, default=3.0, help="minutes per simulated sequence (default 3)")
    ap.add_argument("--out-plot", type=Path, default=Path("sim_vs_real.png"), help="PNG to write")
    ap.add_argument("--json", type=Path, default=None, help="also write the summaries as JSON")
    ap.add_argument("--simulator", type=Path, default=None,
                    help="a simulate.py to measure instead of the installed one (e.g. an earlier version)")
    args = ap.parse_args(argv)

    S = simulator_module(args.simulator)
    SIMULATOR_VERSION = S.SIMULATOR_VERSION
    t0 = time.perf_counter()
    real = load_real(args.real_dir, args.walks, args.seed)
    t1 = time.perf_counter()
    sims = load_sim(args.sim_sequences, args.sim_minutes, args.seed, S=S)
    t2 = time.perf_counter()
    sides = {"real": real, "sim hand": sims["hand"], "sim all": sims["all"]}
    print(f"real: {real.sequences} walks from {args.real_dir.name} ({t1 - t0:.1f} s); simulator v{SIMULATOR_VERSION}: "
          f"{args.sim_sequences} x {args.sim_minutes:g} min, seed {args.seed} ({t2 - t1:.1f} s); 50 Hz, "
          f"gravity-aligned; median (IQR) over walking windows\n")
    summaries = {name: summarize(s) for name, s in sides.items()}
    print_table(summaries)
    plot(sides, args.out_plot, f"simulator v{SIMULATOR_VERSION} vs {real.sequences} real walks (50 Hz, "
                                f"gravity-aligned)")
    print(f"\nfigure: {args.out_plot} ({time.perf_counter() - t0:.1f} s in all)")
    if args.json:
        args.json.write_text(json.dumps(summaries, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
