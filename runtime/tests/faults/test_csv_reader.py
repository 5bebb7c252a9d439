"""Fault class: the CSV reader knows its input (encoding, line ends, time unit) and streams it in blocks."""
import sys
from pathlib import Path

import numpy as np
import pytest
from reader_faults import walk

from tinyio_runtime import io as rio
from tinyio_runtime.io import RecordingError, read_csv_recording, write_recording_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))


@pytest.fixture
def csv_file(tmp_path):
    t, g, a, q, _, pos = walk(4.0)
    return write_recording_csv(tmp_path / "r.csv", t, g, a, q, gt_xy=pos[:, :2]), t


@pytest.mark.parametrize("bom, eol", [(True, b"\n"), (False, b"\r\n"), (True, b"\r\n")])
def test_bom_and_crlf_read_like_plain(csv_file, tmp_path, bom, eol):
    path, t = csv_file
    plain = read_csv_recording(path)
    data = path.read_bytes().replace(b"\n", eol)
    odd = tmp_path / "odd.csv"
    odd.write_bytes((b"\xef\xbb\xbf" if bom else b"") + data)
    rec = read_csv_recording(odd)
    assert np.array_equal(rec.t, plain.t) and np.array_equal(rec.game_rv, plain.game_rv)
    assert np.array_equal(rec.gt_xy, plain.gt_xy) and rec.malformed_rows == 0


def test_millisecond_timestamps_are_named(tmp_path):
    t, g, a, q, _, _ = walk(4.0)
    path = write_recording_csv(tmp_path / "ms.csv", t * 1000, g, a, q)
    with pytest.raises(RecordingError, match=r"look like milliseconds .*200 Hz in milliseconds"):
        read_csv_recording(path)


def test_blocks_give_the_same_recording(csv_file, monkeypatch):
    path, _ = csv_file
    whole = read_csv_recording(path)
    lines = path.read_text().splitlines(keepends=True)
    lines[100] = "1.0,oops,2\n"  # a malformed row in one block, a bad field in another
    lines[500] = lines[500].replace(",", ",x", 1)
    path.write_text("".join(lines))
    monkeypatch.setattr(rio, "CSV_BLOCK_ROWS", 37)
    small = rio.read_csv_recording(path)
    monkeypatch.setattr(rio, "CSV_BLOCK_ROWS", 1 << 20)
    big = rio.read_csv_recording(path)
    assert small.malformed_rows == big.malformed_rows == 1 and len(small) == len(whole) - 1
    for name in ("t", "gyro", "accel", "game_rv", "gt_t", "gt_xy"):
        assert np.array_equal(getattr(small, name), getattr(big, name), equal_nan=True)
    assert np.isnan(small.gyro[498, 0]) and not np.isnan(whole.gyro[498, 0])


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/status")
def test_reading_memory_is_about_the_arrays_not_the_text(tmp_path):
    # 300k rows (34 MB of CSV): the whole-file reader grew RSS by 6.6x the arrays it returned, this one by 2.1x
    # (1.3x at 1e6 rows: one block of text and numbers is a fixed cost)
    from bench_csv_memory import measure, write_csv  # the benchmark's own writer and fresh-process measurement

    path = tmp_path / "big.csv"
    write_csv(path, 300_000)
    before_kb, peak_kb, arrays, _ = measure(path)
    grown = (peak_kb - before_kb) * 1024
    assert grown < 3.0 * arrays, f"reading took {grown / 1e6:.0f} MB for {arrays / 1e6:.0f} MB of arrays"
