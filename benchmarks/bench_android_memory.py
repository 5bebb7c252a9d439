"""Peak memory of reading an Android sensor log: prints the log's size, the samples and the RSS the read adds.

    python benchmarks/bench_android_memory.py --samples 2000000 [--gzip] [--long-line-mb 50]

Writes a log (Indoor Location Competition format) of ``--samples`` accelerometer lines at 200 Hz, with as many
gyroscope and game-rotation-vector lines on their own clocks, into a temporary folder (gzip-compressed with
``--gzip``; ``--long-line-mb`` adds one line of that many MB), then reads it with
``tinyio_runtime.android.read_android_log`` in a fresh process and reports that process's RSS before the read and
its peak RSS after it (/proc/self/status VmRSS and VmHWM; Linux), as benchmarks/bench_csv_memory.py does for CSV.
"""
from __future__ import annotations

import argparse
import gzip
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = """
import sys
from tinyio_runtime.android import read_android_log
def status(key):  # kB; VmHWM is this process's peak RSS
    return int(next(ln for ln in open('/proc/self/status') if ln.startswith(key)).split()[1])
before = status('VmRSS:')
rec = read_android_log(sys.argv[1])
after = status('VmHWM:')
arrays = sum(a.nbytes for a in (rec.t, rec.gyro, rec.accel, rec.game_rv, rec.gt_t, rec.gt_xy) if a is not None)
print(before, after, arrays, len(rec), rec.malformed_rows)
"""
T0_MS = 1574655839878


def _lines(kind: str, t_ms: np.ndarray, values: np.ndarray) -> list:
    return [f"{tm}\t{kind}\t" + "\t".join(f"{v:.7g}" for v in row) + "\t3" for tm, row in zip(t_ms, values)]


def write_log(path: Path, samples: int, long_line_mb: float = 0.0) -> None:
    """A log of ``samples`` accelerometer lines at 200 Hz plus gyroscope and game rotation vector lines, written
    in blocks (so writing it does not need the memory either), gzip-compressed when ``path`` ends in .gz."""
    rng = np.random.default_rng(0)
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "wt") as f:
        f.write(f"#\tstartTime:{T0_MS}\n#\tBrand:BENCH\tModel:LOG\n")
        for start in range(0, samples, 50_000):
            n = min(50_000, samples - start)
            k = start + np.arange(n)
            rows = []
            for kind, offset, width in (("TYPE_ACCELEROMETER", 0, 3), ("TYPE_GYROSCOPE", 2, 3),
                                        ("TYPE_GAME_ROTATION_VECTOR", 3, 3)):
                t_ms = T0_MS + k * 5 + offset
                values = rng.normal(size=(n, width))
                if kind == "TYPE_GAME_ROTATION_VECTOR":
                    values = values / (2.0 * np.linalg.norm(values, axis=1, keepdims=True))
                rows += list(zip(t_ms, _lines(kind, t_ms, values)))
            rows.sort(key=lambda r: r[0])
            f.write("\n".join(text for _, text in rows) + "\n")
            if long_line_mb and start == 0:
                f.write(f"{T0_MS + 100}\tTYPE_ACCELEROMETER\t" + "1 " * int(long_line_mb * 5e5) + "\n")


def measure(path: Path) -> tuple:
    """(RSS before the read kB, peak RSS after kB, bytes of the arrays read, samples, malformed lines) of a
    fresh process."""
    out = subprocess.run([sys.executable, "-c", CHILD, str(path)], check=True, capture_output=True, text=True)
    return tuple(int(v) for v in out.stdout.split())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--gzip", action="store_true")
    parser.add_argument("--long-line-mb", type=float, default=0.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("walk.txt.gz" if args.gzip else "walk.txt")
        write_log(path, args.samples, args.long_line_mb)
        before, after, arrays, rows, malformed = measure(path)
        size = path.stat().st_size
    print(f"{rows} samples, {size / 1e6:.0f} MB of log{' (gzip)' if args.gzip else ''}: peak RSS "
          f"{before / 1024:.0f} MB before the read, {after / 1024:.0f} MB after (+{(after - before) / 1024:.0f} MB; "
          f"the arrays read are {arrays / 1e6:.0f} MB: {(after - before) * 1024 / max(arrays, 1):.2f}x); "
          f"{malformed} malformed lines")


if __name__ == "__main__":
    main()
