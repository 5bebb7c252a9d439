"""Fault class: the Android log reader never falls over (issue 21): corrupt gzip data, absurd values, time
stamps in another unit or rounded, lines far out of order, a 50 MB line, and memory bounded like the CSV
reader's. Each case raised a traceback, was misread or took several times the memory before."""
import gzip
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the runtime tests' helpers
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))

from android_logs import T0_MS, sensor_values, write_log  # noqa: E402

from tinyio_runtime import android  # noqa: E402
from tinyio_runtime.io import RecordingError, read_recording  # noqa: E402


def _corrupt_deflate(data: bytes) -> bytes:
    """The gzip file with four bytes inside its deflate stream set so that zlib itself fails (not only the
    CRC at the end): the first such spot after the middle."""
    for k in range(64):
        at = len(data) // 2 + 37 * k
        bad = data[:at] + b"\xff\xff\xff\xff" + data[at + 4:]
        try:
            gzip.decompress(bad)
        except zlib.error:
            return bad
        except (OSError, EOFError):
            continue
    raise AssertionError("no spot found where zlib fails")


def test_corrupt_gzip_data_is_one_line_not_a_zlib_traceback(tmp_path):
    data = write_log(tmp_path / "w.txt.gz", seconds=20.0).read_bytes()
    bad = _corrupt_deflate(data)
    with pytest.raises(zlib.error):  # what the reader used to let through
        gzip.decompress(bad)
    (tmp_path / "bad.txt.gz").write_bytes(bad)
    with pytest.raises(RecordingError, match="corrupt compressed data .*the file is damaged") as exc:
        read_recording(tmp_path / "bad.txt.gz")
    assert "\n" not in str(exc.value) and "bad.txt.gz" in str(exc.value)


def test_bytes_changed_without_breaking_zlib_fail_the_crc_in_one_line(tmp_path):
    data = bytearray(write_log(tmp_path / "w.txt.gz", seconds=20.0).read_bytes())
    at = len(data) // 3
    data[at:at + 4] = b"\x00\x00\x00\x00"
    (tmp_path / "crc.txt.gz").write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt compressed data|cannot read") as exc:
        read_recording(tmp_path / "crc.txt.gz")
    assert "\n" not in str(exc.value)


def test_absurd_values_are_counted_not_an_overflow(tmp_path):
    garbage = [f"{T0_MS + 3000}\tTYPE_GAME_ROTATION_VECTOR\t1e200\t0\t0\t1",
               f"{T0_MS + 3000}\tTYPE_ACCELEROMETER\t1e200\t0\t9.8\t3",
               f"{T0_MS + 3000}\tTYPE_GYROSCOPE\t0\t-3e7\t0\t3",
               f"{'9' * 400}\tTYPE_GYROSCOPE\t0\t0\t0\t3"]
    path = write_log(tmp_path / "a.txt", seconds=8.0, game=True, garbage=garbage)
    rec = android.read_android_log(path)
    assert rec.malformed_rows == 4 and rec.meta["absurd_lines"] == 4
    assert np.abs(rec.accel).max() < 20 and np.abs(rec.gyro).max() < 1
    accel, _, _ = sensor_values(rec.t - T0_MS / 1000.0)
    np.testing.assert_allclose(rec.accel, accel, atol=1e-5)


@pytest.mark.parametrize("scale, words", [(10**6, "look like nanoseconds, not the format's milliseconds"),
                                          (10**3, "look like microseconds, not the format's milliseconds"),
                                          (None, "quantised to 1 ms.*whole seconds, not milliseconds")])
def test_time_stamps_in_another_unit_are_named(tmp_path, scale, words):
    path = write_log(tmp_path / "u.txt", seconds=8.0, rate=50.0)
    lines = []
    for line in path.read_text().splitlines():
        parts = line.split("\t")
        if parts[0].isdigit():
            ms = int(parts[0])
            parts[0] = str(ms * scale if scale else ms // 1000)
        lines.append("\t".join(parts))
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=words) as exc:
        read_recording(path)
    assert "\n" not in str(exc.value) and "TYPE_ACCELEROMETER" in str(exc.value)


def test_a_line_far_out_of_order_is_counted_and_dropped(tmp_path):
    """A gyroscope line 147 s late (in a later 1 MB chunk) would change samples already written: dropped and
    counted (real logs are in order); lines a little out of order are sorted in, as before."""
    path = write_log(tmp_path / "o.txt", seconds=200.0, out_of_order=30)  # 2.5 MB: several 1 MB chunks
    lines = path.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if "\tTYPE_GYROSCOPE\t" in ln and int(ln.split("\t")[0]) - T0_MS > 3000)
    moved = lines.pop(i)
    j = next(k for k, ln in enumerate(lines) if ln[0].isdigit() and int(ln.split("\t")[0]) - T0_MS > 150_000)
    lines.insert(j, moved)
    path.write_text("\n".join(lines) + "\n")
    rec = android.read_android_log(path)
    assert rec.meta["late_lines"] == {"TYPE_GYROSCOPE": 1} and np.all(np.diff(rec.t) > 0)
    _, gyro, _ = sensor_values(rec.t - T0_MS / 1000.0)
    np.testing.assert_allclose(rec.gyro, gyro, atol=1e-4)


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/status")
def test_a_50_mb_line_costs_no_memory(tmp_path):
    # the line-by-line reader held the 50 MB line and its 25 million split fields: +650 MB
    from bench_android_memory import measure
    from bench_android_memory import write_log as write_big_log

    path = tmp_path / "long.txt"
    write_big_log(path, 20_000, long_line_mb=50)
    before_kb, peak_kb, arrays, rows, malformed = measure(path)
    assert malformed == 1 and rows > 19_000
    assert (peak_kb - before_kb) * 1024 < 40e6, f"the read took {(peak_kb - before_kb) / 1024:.0f} MB"


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/status")
def test_reading_memory_is_about_the_arrays_not_the_text(tmp_path):
    # 150k accelerometer samples (30 MB of log): the line-by-line reader grew RSS by 5.2x the arrays it
    # returned; this one by less than 2x (a chunk of lines is a fixed cost; see bench_android_memory.py)
    from bench_android_memory import measure
    from bench_android_memory import write_log as write_big_log

    path = tmp_path / "big.txt"
    write_big_log(path, 150_000)
    before_kb, peak_kb, arrays, rows, _ = measure(path)
    grown = (peak_kb - before_kb) * 1024
    assert rows > 149_000 and grown < 2.0 * arrays, f"reading took {grown / 1e6:.0f} MB for {arrays / 1e6:.0f} MB"
