"""Fault class: the sample rate and time unit are read from the timestamps, never assumed to be 200 Hz."""
import gzip
import json

import numpy as np
import pytest
from reader_faults import REAL_DATA, model, walk, write_walk  # noqa: F401 (model: a fixture)

from tinyio_runtime import ronin, timebase
from tinyio_runtime.cli import main
from tinyio_runtime.io import RecordingError, read_recording, write_recording_csv

pytest.importorskip("h5py")


@pytest.mark.parametrize("rate, jitter", [(100.0, 0.0), (50.0, 0.0), (400.0, 0.0), (100.0, 0.3), (200.0, 0.3)])
def test_rate_is_measured(rate, jitter):
    t = walk(10.0, rate, jitter)[0]
    assert timebase.estimate_rate_hz(t) == pytest.approx(rate, rel=0.02)
    assert timebase.is_at_rate(t, 200.0) == (rate == 200.0)


@pytest.mark.parametrize("scale, unit", [(1e3, "milliseconds"), (1e6, "microseconds"), (1e9, "nanoseconds")])
def test_time_units_are_named(scale, unit):
    t = walk(5.0, 200.0)[0] * scale
    assert unit in timebase.time_unit_problem(t)
    assert timebase.time_unit_problem(t / scale) is None


@pytest.mark.parametrize("rate, jitter", [(100.0, 0.0), (50.0, 0.0), (400.0, 0.0), (100.0, 0.3)])
def test_sequences_are_resampled_to_the_model_rate(tmp_path, rate, jitter):
    write_walk(tmp_path / "seq", seconds=12.0, rate=rate, jitter=jitter)
    raw = ronin.load_sequence(tmp_path / "seq")
    (seq,) = ronin.load_sequences(tmp_path, rate_hz=200.0)
    assert seq.resampled_from_hz == pytest.approx(rate, rel=0.02)
    assert np.allclose(np.diff(seq.ts), 1 / 200.0)
    assert seq.n_frames == pytest.approx(raw.duration * 200 + 1, abs=2)
    # the resampled values lie on the recording's own curve (linear interpolation of the same samples)
    for k in range(6):
        assert np.allclose(seq.features[:, k], np.interp(seq.ts, raw.ts, raw.features[:, k]), atol=2e-3)
    assert np.allclose(seq.gt_pos[:, :2], np.stack([np.interp(seq.ts, raw.ts, raw.gt_pos[:, i]) for i in (0, 1)], 1))


def test_sequence_at_the_model_rate_is_taken_frame_for_frame(tmp_path):
    write_walk(tmp_path / "seq", seconds=5.0, rate=200.0, jitter=0.3)
    raw = ronin.load_sequence(tmp_path / "seq")
    assert ronin.conform_rate(raw, 200.0) is raw


def test_reckon_says_it_resampled_and_rte_follows_the_rate(tmp_path, model, capsys):
    write_walk(tmp_path / "seq", seconds=30.0, rate=100.0)
    code = main([model, "-i", str(tmp_path / "seq"), "-o", str(tmp_path / "t.csv"), "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(out)
    assert summary["resampled"] and summary["input_rate_hz"] == pytest.approx(100.0)
    assert summary["metrics"]["frames_per_minute"] == 6000  # one minute at 100 Hz, not RoNIN's 12000
    code = main([model, "-i", str(tmp_path / "seq"), "-o", str(tmp_path / "t.csv")])
    out, _ = capsys.readouterr()
    assert "at 100 Hz, resampled to the model's 200 Hz" in out


@pytest.mark.parametrize("scale, unit", [(1e3, "milliseconds"), (1e9, "nanoseconds")])
def test_reckon_names_the_time_unit(tmp_path, model, capsys, scale, unit):
    write_walk(tmp_path / "seq", seconds=5.0, time_scale=scale)
    t, g, a, q, _, pos = walk(5.0)
    write_recording_csv(tmp_path / "r.csv", t * scale, g, a, q)
    for source in (tmp_path / "seq", tmp_path / "r.csv"):
        code = main([model, "-i", str(source), "-o", str(tmp_path / "t.csv")])
        _, err = capsys.readouterr()
        assert code == 2 and len(err.strip().splitlines()) == 1
        assert err.startswith("tinyio-reckon: error:") and f"look like {unit}" in err


def _android_walk_csv(path, dest, seconds_unit):
    """The accelerometer, gyroscope and rotation-vector lines of one Android log, as the reckoner's CSV."""
    rows = {"TYPE_ACCELEROMETER": {}, "TYPE_GYROSCOPE": {}, "TYPE_ROTATION_VECTOR": {}}
    with gzip.open(path, "rt") as f:
        for line in f:
            parts = line.rstrip("\n").split("\t")
            if len(parts) >= 5 and parts[1] in rows:
                rows[parts[1]][int(parts[0])] = [float(v) for v in parts[2:5]]
    common = sorted(set(rows["TYPE_ACCELEROMETER"]) & set(rows["TYPE_GYROSCOPE"]) & set(rows["TYPE_ROTATION_VECTOR"]))
    t = np.array(common, np.float64)
    acc = np.array([rows["TYPE_ACCELEROMETER"][k] for k in common])
    gyr = np.array([rows["TYPE_GYROSCOPE"][k] for k in common])
    xyz = np.array([rows["TYPE_ROTATION_VECTOR"][k] for k in common])
    w = np.sqrt(np.clip(1 - (xyz ** 2).sum(1), 0, None))
    t = (t - t[0]) / 1000.0 if seconds_unit else t
    return write_recording_csv(dest, t, gyr, acc, np.column_stack([w, xyz]))


@pytest.mark.skipif(not REAL_DATA.is_dir(), reason=f"real phone walks not present ({REAL_DATA}): put the Indoor "
                                                   f"Location Competition 2.0 sample data there, as "
                                                   f"site1/<floor>/<walk>.txt.gz "
                                                   f"(github.com/location-competition/indoor-location-competition-20, "
                                                   f"data/site1/<floor>/path_data_files/*.txt, each gzipped)")
def test_real_android_walk_in_ms_then_in_seconds(tmp_path, model, capsys):
    walk_file = sorted(REAL_DATA.glob("*/*/*.txt.gz"))[0]
    ms = _android_walk_csv(walk_file, tmp_path / "ms.csv", seconds_unit=False)
    with pytest.raises(RecordingError, match="look like milliseconds"):
        read_recording(ms)
    s = _android_walk_csv(walk_file, tmp_path / "s.csv", seconds_unit=True)
    code = main([model, "-i", str(s), "-o", str(tmp_path / "t.csv")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "resampled to the model's 200 Hz" in out  # the phone logs at ~50 Hz
