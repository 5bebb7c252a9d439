"""Training on waypoint-supervised phone logs: labels from the waypoint polyline, the map <-> orientation-frame
yaw offset, and a short training run that lowers its loss. The logs are written here, in the Android format."""
import gzip
from pathlib import Path

import numpy as np
import pytest
import torch

from tinyio_export.checkpoint import load_checkpoint
from tinyio_export.cli import main as cli_main
from tinyio_export.data.simulate import simulate_sequence
from tinyio_export.data.training_set import find_sources, windows_of
from tinyio_export.data.waypoints import floor_offset, polyline_targets, yaw_offsets
from tinyio_export.nets import TinyIOConfig, build_model
from tinyio_export.train import TrainSettings, _evaluate_loss, train

T0_MS = 1574559495000
SMALL = dict(stem_width=8, stage_widths=(8, 8, 16), stage_depths=(1, 1, 1), end_width=16, head_transition=8,
             head_fc=16)


def write_sim_log(path: Path, seed: int, map_yaw: float, seconds: float = 40.0, rate: float = 50.0) -> Path:
    """A simulated hand-held walk as an Android log: sensors at ``rate`` Hz with ms jitter, one waypoint every
    5 s, waypoints in a map frame rotated by ``map_yaw`` from the orientation's world frame."""
    sim = simulate_sequence(seed, seconds / 60.0, placement="hand")
    truth, ts = sim["truth"], sim["ts"]
    rng = np.random.default_rng(seed)
    step = int(round(200 / rate))
    lines = ["#\tstartTime:%d" % T0_MS, "#\tBrand:SIM\tModel:test\tAndroidName:14\tAPILevel:34"]
    c, s = np.cos(map_yaw), np.sin(map_yaw)
    xy = truth["body_pos"][:, :2] @ np.array([[c, s], [-s, c]])
    for k in range(0, len(ts), step):
        ms = T0_MS + int(round(ts[k] * 1000 + rng.uniform(-3, 3)))
        q = truth["ori"][k] * (1 if truth["ori"][k][0] >= 0 else -1)
        a, g = truth["accel"][k], truth["gyro"][k]
        lines.append(f"{ms}\tTYPE_ACCELEROMETER\t{a[0]:.6f}\t{a[1]:.6f}\t{a[2]:.6f}\t3")
        lines.append(f"{ms + 1}\tTYPE_GYROSCOPE\t{g[0]:.6f}\t{g[1]:.6f}\t{g[2]:.6f}\t3")
        lines.append(f"{ms + 2}\tTYPE_ROTATION_VECTOR\t{q[1]:.8f}\t{q[2]:.8f}\t{q[3]:.8f}\t3")
    for k in range(0, len(ts), int(5 * 200)):
        lines.append(f"{T0_MS + int(round(ts[k] * 1000))}\tTYPE_WAYPOINT\t{xy[k, 0]:.4f}\t{xy[k, 1]:.4f}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    return path


def test_polyline_targets_hand_computed():
    t = np.arange(0, 20, 0.005)  # 200 Hz
    wp_t, wp_xy = np.array([1.0, 6.0, 11.0]), np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 10.0]])
    v = polyline_targets(t, wp_t, wp_xy, 200, 200.0)
    assert v.shape == (len(t) - 200, 2)
    assert np.isnan(v[t[:-200] < 1.0]).all() and np.isnan(v[t[:-200] + 1.0 > 11.0]).all()
    np.testing.assert_allclose(v[np.argmin(np.abs(t - 2.0))], [1.0, 0.0], atol=1e-9)  # 1 m/s east
    np.testing.assert_allclose(v[np.argmin(np.abs(t - 7.0))], [0.0, 2.0], atol=1e-9)  # 2 m/s north
    np.testing.assert_allclose(v[np.argmin(np.abs(t - 5.5))], [0.5, 1.0], atol=1e-9)  # half a second each


def test_yaw_offset_recovered_and_odd_walk_falls_back(tmp_path):
    # seeds 10, 11, 15: the phone in portrait; seed 12: held in landscape, its forward axis ~90 deg off
    for seed in (10, 11, 12, 15):
        write_sim_log(tmp_path / "floor" / f"walk{seed}.txt.gz", seed=seed, map_yaw=np.radians(40.0))
    walks = find_sources([tmp_path]).walks
    offsets = {name: np.degrees(v) for name, v in yaw_offsets(walks).items()}
    assert set(offsets) == {w.name for w in walks}
    floor = np.degrees(floor_offset(np.array([w.forward_offset[0] for w in walks]),
                                    np.array([w.forward_offset[1] for w in walks])))
    assert abs(floor - 40.0) < 10.0, floor  # hand-held, phone top forward: within the hand's sway
    # every walk's labels use an offset near the truth, including a walk held in landscape (~90 deg off)
    assert all(abs(v - 40.0) < 20.0 for v in offsets.values()), offsets
    odd = walks[0]
    odd.forward_offset = (np.radians(130.0), odd.forward_offset[1])
    floor_now = floor_offset(np.array([w.forward_offset[0] for w in walks]),
                             np.array([w.forward_offset[1] for w in walks]))
    assert abs(np.degrees(floor_now) - 40.0) < 10.0
    assert yaw_offsets(walks)[odd.name] == pytest.approx(floor_now)  # an outlier takes its floor's


def test_short_training_on_waypoint_logs_lowers_its_loss(tmp_path):
    for i in range(3):
        write_sim_log(tmp_path / "train" / "F1" / f"w{i}.txt.gz", seed=20 + i, map_yaw=0.5)
    write_sim_log(tmp_path / "val" / "F2" / "v0.txt.gz", seed=30, map_yaw=0.5)
    train_set = windows_of(find_sources([tmp_path / "train"]), 200, 20)
    val_set = windows_of(find_sources([tmp_path / "val"]), 200, 20)
    assert len(train_set) > 100 and np.isfinite(train_set.batch(np.arange(len(train_set)))[1]).all()
    config = TinyIOConfig(**SMALL)
    torch.manual_seed(0)
    before = _evaluate_loss(build_model(config), train_set, 64)
    settings = TrainSettings(epochs=6, batch_size=32, lr=1e-2, seed=0, max_batches_per_epoch=12, plateau_patience=10)
    # validated on its own windows, so the kept model is the one that fits the waypoint labels best
    result = train(train_set, train_set, tmp_path / "m.pt", settings, config=config, progress=False)
    after = _evaluate_loss(load_checkpoint(tmp_path / "m.pt").model, train_set, 64)
    losses = [h["train_loss"] for h in result["history"]]
    assert losses[-1] < 0.9 * losses[0]
    assert after < 0.85 * before
    assert len(val_set) > 0 and _evaluate_loss(load_checkpoint(tmp_path / "m.pt").model, val_set, 64) < 1.0


def test_train_cli_mixes_logs_and_fine_tunes(tmp_path, capsys):
    write_sim_log(tmp_path / "logs" / "F1" / "a.txt.gz", seed=40, map_yaw=0.0)
    write_sim_log(tmp_path / "logs" / "F1" / "b.txt.gz", seed=41, map_yaw=0.0)
    (tmp_path / "logs" / "F1" / "broken.txt").write_text("1574559495000\tTYPE_ACCELEROMETER\t0\t0\t9.8\t3\n")
    out = tmp_path / "ft.pt"
    code = cli_main(["train", "--data", str(tmp_path / "logs"), "--out", str(out), "--init",
                     "models/tinyio/tinyio_demo.pt", "--epochs", "1", "--max-batches", "2", "--batch-size", "8"])
    err = capsys.readouterr().err
    assert code == 0 and out.is_file()
    assert "broken.txt" in err and "skipped" in err  # the unusable log is named, the rest trained on
    ckpt = torch.load(out, map_location="cpu", weights_only=True)
    assert ckpt["provenance"]["real_walks"] == 1 and ckpt["provenance"]["init"].endswith("tinyio_demo.pt")


def test_train_cli_refuses_a_folder_without_data(tmp_path):
    (tmp_path / "empty").mkdir()
    assert cli_main(["train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "m.pt")]) == 2
