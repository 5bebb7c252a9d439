"""Peak memory of reading a recording CSV: prints the file size, the rows and the RSS the read adds.

    python benchmarks/bench_csv_memory.py --rows 1000000

Writes a CSV of `--rows` rows (t, gyro, accel, game_rv, gt_x, gt_y at 200 Hz) into a temporary folder, then
reads it with `tinyio_runtime.io.read_csv_recording` in a fresh process and reports that process's RSS before
the read and its peak RSS after it (/proc/self/status VmRSS and VmHWM; Linux).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = """
import sys
import numpy as np
from tinyio_runtime.io import read_csv_recording
def status(key):  # kB; VmHWM is this process's peak RSS (getrusage's ru_maxrss survives exec from a big parent)
    return int(next(ln for ln in open('/proc/self/status') if ln.startswith(key)).split()[1])
before = status('VmRSS:')
rec = read_csv_recording(sys.argv[1])
after = status('VmHWM:')
arrays = sum({id(a): a.nbytes for a in (rec.t, rec.gyro, rec.accel, rec.game_rv, rec.gt_t, rec.gt_xy)
              if a is not None}.values())  # gt_t may be t itself
print(before, after, arrays, len(rec))
"""


def write_csv(path: Path, rows: int) -> None:
    """A CSV in the reckoner's format, written in blocks (so writing it does not need the memory either)."""
    rng = np.random.default_rng(0)
    with open(path, "w") as f:
        f.write("t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz,gt_x,gt_y\n")
        for start in range(0, rows, 100_000):
            n = min(100_000, rows - start)
            block = rng.normal(size=(n, 13))
            block[:, 0] = (start + np.arange(n)) / 200.0
            block[:, 7:11] = [1.0, 0.0, 0.0, 0.0]
            np.savetxt(f, block, delimiter=",", fmt="%.9g")


def measure(path: Path) -> tuple[int, int, int, int]:
    """(RSS before the read, peak RSS after, bytes of the arrays read, rows) of a fresh process, in kB/bytes."""
    out = subprocess.run([sys.executable, "-c", CHILD, str(path)], check=True, capture_output=True, text=True)
    before, after, arrays, rows = (int(v) for v in out.stdout.split())
    return before, after, arrays, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rec.csv"
        write_csv(path, args.rows)
        before, after, arrays, rows = measure(path)
        size = path.stat().st_size
    print(f"{rows} rows, {size / 1e6:.0f} MB of CSV: peak RSS {before / 1024:.0f} MB before the read, "
          f"{after / 1024:.0f} MB after (+{(after - before) / 1024:.0f} MB; the arrays read are {arrays / 1e6:.0f} MB)")


if __name__ == "__main__":
    main()
