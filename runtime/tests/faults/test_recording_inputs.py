"""Fault class: what read_recording is given is told by its content (gzip, zip, CSV, log), compressed CSV streams
like plain CSV, and time stamps written with too few digits are named instead of silently dropped."""
import gzip
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the runtime tests' helpers
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))

from android_logs import write_log  # noqa: E402
from reader_faults import walk  # noqa: E402
from recorder_exports import write_phyphox, write_sensor_logger  # noqa: E402

from tinyio_runtime import frames  # noqa: E402
from tinyio_runtime.io import RecordingError, read_csv_recording, read_raw_recording, write_recording_csv  # noqa: E402

TYREX = Path(os.environ.get("TINYIO_TYREX_DATA", Path(__file__).resolve().parents[4] / "shared" / "data"
                            / "tyrex-attitude"))


def test_time_stamps_rounded_to_seconds_are_named(tmp_path):
    """Epoch seconds written with no decimals: 99 of every 100 samples repeat; refused in one line naming the
    quantum and the counts (the reckoner used to drop the repeats and say only "no position estimate")."""
    t, g, a, q, _, _ = walk(30.0, rate=100.0, t0=1_700_000_000.0)
    path = write_recording_csv(tmp_path / "r.csv", np.floor(t), g, a, q)
    with pytest.raises(RecordingError, match=r"column t: time stamps look quantised to 1 s: 2970 of 3000 samples "
                                             r"repeat the time stamp before them \(30 distinct times\)") as exc:
        read_csv_recording(path)
    assert "\n" not in str(exc.value)


def test_a_few_repeats_are_no_quantisation(tmp_path):
    t, g, a, q, _, _ = walk(10.0)
    t = t.copy()
    t[100:150:2] = t[99:149:2]  # 25 repeated stamps of 2000: the reckoner drops and counts them
    rec = read_csv_recording(write_recording_csv(tmp_path / "r.csv", t, g, a, q))
    assert len(rec) == len(t)


def test_gzip_csv_reads_like_the_plain_one(tmp_path):
    t, g, a, q, _, pos = walk(10.0)
    plain = write_recording_csv(tmp_path / "r.csv", t, g, a, q, gt_xy=pos[:, :2])
    packed = tmp_path / "r.csv.gz"
    with open(plain, "rb") as src, gzip.open(packed, "wb") as dst:
        shutil.copyfileobj(src, dst)
    a_rec, b_rec = read_csv_recording(plain), read_raw_recording(packed)
    assert b_rec.kind == "csv" and b_rec.name == "r"
    for name in ("t", "gyro", "accel", "game_rv", "gt_t", "gt_xy"):
        assert np.array_equal(getattr(a_rec, name), getattr(b_rec, name))


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/status")
def test_gzip_csv_memory_is_about_the_arrays(tmp_path):
    from bench_csv_memory import measure, write_csv

    path = tmp_path / "big.csv"
    write_csv(path, 300_000)
    packed = tmp_path / "big.csv.gz"
    with open(path, "rb") as src, gzip.open(packed, "wb", compresslevel=1) as dst:
        shutil.copyfileobj(src, dst)
    path.unlink()
    before_kb, peak_kb, arrays, rows = measure(packed)
    assert rows == 300_000 and (peak_kb - before_kb) * 1024 < 3.0 * arrays


def test_recognised_by_content_not_by_name(tmp_path):
    t, g, a, q, _, _ = walk(4.0)
    csv_text = write_recording_csv(tmp_path / "x.csv", t, g, a, q).read_bytes()
    (tmp_path / "csv_named.txt.gz").write_bytes(gzip.compress(csv_text))  # a gzip CSV with a log's name
    assert read_raw_recording(tmp_path / "csv_named.txt.gz").kind == "csv"
    log = write_log(tmp_path / "w.txt", seconds=6.0)
    shutil.copy(log, tmp_path / "log_named.csv")  # a log with a CSV's name
    assert read_raw_recording(tmp_path / "log_named.csv").kind == "android"
    assert read_raw_recording(write_sensor_logger(tmp_path / "sl.bin", "android")).kind == "sensorlogger"
    assert read_raw_recording(write_phyphox(tmp_path / "ph.bin")).kind == "phyphox"


def test_zip_or_folder_of_something_else_is_one_line(tmp_path):
    import zipfile

    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("notes.txt", "hello")
        z.writestr("photo.jpg", b"\xff\xd8")
    with pytest.raises(RecordingError, match="neither a Sensor Logger nor a phyphox export .*notes.txt"):
        read_raw_recording(tmp_path / "other.zip")
    (tmp_path / "cut.zip").write_bytes((tmp_path / "other.zip").read_bytes()[:30])
    with pytest.raises(RecordingError) as exc:
        read_raw_recording(tmp_path / "cut.zip")
    assert "\n" not in str(exc.value)
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "list.csv").write_text("a,b\n1,2\n")
    with pytest.raises(RecordingError, match="a folder that is no recording: no RoNIN data.hdf5.*holds list.csv"):
        read_raw_recording(tmp_path / "notes")


@pytest.mark.parametrize("phone, rate", [("nexus5", 199.0), ("iphone5", 100.7)])
def test_tyrex_recordings_read_directly_from_gzip(phone, rate):
    files = sorted((TYREX / phone).glob("*.csv.gz"))
    if not files:
        pytest.skip(f"Tyrex recordings not available ({TYREX}/{phone}; set TINYIO_TYREX_DATA to the folder "
                    f"holding nexus5/ and iphone5/: the Inria Tyrex attitude benchmark's recordings without magnetic "
                    f"disturbance, github.com/tyrex-team/benchmarks-attitude-smartphones, in this project's CSV "
                    f"layout t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz,gt_x,gt_y as .csv.gz)")
    rec = read_raw_recording(files[0])
    assert rec.kind == "csv" and rec.malformed_rows == 0 and rec.has_gt and len(rec) > 10_000
    assert abs(1.0 / np.median(np.diff(rec.t)) - rate) < 2.0
    world_z = frames.quat_rotate(rec.game_rv, rec.accel)[:, 2]
    assert abs(np.mean(world_z) - 9.81) < 1.0 and "accel_converted" not in rec.meta  # converted already
