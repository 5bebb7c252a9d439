"""Training lowers the loss, is deterministic and resumable; evaluation computes RoNIN metrics."""
import json

import numpy as np
import pytest
import torch

from tinyio_export import TinyIOConfig, load_checkpoint
from tinyio_export.cli import main
from tinyio_export.data.simulate import simulate_dataset
from tinyio_export.data.windows import load_window_set, rotate_horizontally
from tinyio_export.evaluate import evaluate_sequences, zero_velocity
from tinyio_export.train import TrainSettings, train
from tinyio_runtime.ronin import load_sequences

SMALL = TinyIOConfig(
    stem_width=8,
    stage_widths=(8, 16),
    stage_depths=(1, 1),
    stage_strides=(2, 2),
    end_width=16,
    head_transition=8,
    head_fc=32,
    dpaa_reduction=4,
    head_dropout=0.0,
)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    simulate_dataset(root / "train", sequences=2, minutes=1.0, seed=11)
    simulate_dataset(root / "val", sequences=1, minutes=1.0, seed=12)
    return root


def _run(data, out, epochs, seed=0, resume=False):
    settings = TrainSettings(epochs=epochs, batch_size=32, lr=3e-3, seed=seed, max_batches_per_epoch=12)
    return train(load_window_set(data / "train", step=20), load_window_set(data / "val", step=40), out, settings,
                 resume=resume, config=SMALL, progress=False)


def test_a_short_run_lowers_the_loss_and_writes_our_checkpoint(data, tmp_path):
    result = _run(data, tmp_path / "m.pt", epochs=3)
    history = result["history"]
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    assert result["best_val_loss"] <= history[0]["val_loss"]
    ckpt = load_checkpoint(tmp_path / "m.pt")
    assert ckpt.config == SMALL and ckpt.form == "train"
    assert ckpt.provenance["made_by"] == "train" and len(ckpt.provenance["history"]) == 3


def test_training_is_deterministic_and_resumable(data, tmp_path):
    _run(data, tmp_path / "a.pt", epochs=2)
    _run(data, tmp_path / "b.pt", epochs=2)
    _run(data, tmp_path / "c.pt", epochs=1)
    _run(data, tmp_path / "c.pt", epochs=2, resume=True)  # continues from c.pt.resume
    a, b, c = (load_checkpoint(tmp_path / f"{n}.pt").model.state_dict() for n in "abc")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert all(torch.equal(a[k], c[k]) for k in a)
    other = _run(data, tmp_path / "d.pt", epochs=1, seed=5)
    assert other["history"][0]["train_loss"] != _run(data, tmp_path / "e.pt", epochs=1)["history"][0]["train_loss"]


def test_horizontal_rotation_keeps_vertical_and_norms():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 6, 20)).astype(np.float32), rng.normal(size=(5, 2)).astype(np.float32)
    xr, yr = rotate_horizontally(x, y, np.full(5, np.pi / 2))
    assert np.allclose(xr[:, 2], x[:, 2]) and np.allclose(xr[:, 5], x[:, 5])
    assert np.allclose(xr[:, 0], -x[:, 1], atol=1e-6) and np.allclose(yr[:, 1], y[:, 0], atol=1e-6)


def test_evaluate_zero_velocity_by_hand(data):
    seqs = load_sequences(data / "val")
    result = evaluate_sequences(zero_velocity, seqs)
    seq = seqs[0]
    gt = seq.gt_pos[:, :2]
    expected_ate = np.sqrt(np.mean((gt[0] - gt) ** 2))  # the walker is placed at the start and stays
    assert result["sequences"][0]["ate"] == pytest.approx(expected_ate, rel=1e-9)
    assert result["sequences"][0]["pde"] == pytest.approx(
        np.linalg.norm(gt[-1] - gt[0]) / np.linalg.norm(np.diff(gt, axis=0), axis=1).sum(), rel=1e-9)


def test_evaluate_cli_on_a_checkpoint(data, tmp_path, capsys):
    _run(data, tmp_path / "m.pt", epochs=1)
    assert main(["evaluate", str(tmp_path / "m.pt"), "--data", str(data / "val"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["trajectory_convention"] == "ronin" and report["sequences"][0]["ate"] > 0
    assert set(report["mean"]) == {"ate", "rte", "pde"}
    assert main(["evaluate", str(tmp_path / "missing.pt"), "--data", str(data / "val")]) == 2
    assert main(["evaluate", str(tmp_path / "m.pt"), "--data", str(tmp_path / "nothing")]) == 2


def test_train_refuses_to_overwrite_without_force(data, tmp_path, capsys):
    (tmp_path / "m.pt").write_bytes(b"x")
    assert main(["train", "--data", str(data / "train"), "--out", str(tmp_path / "m.pt")]) == 2
    assert "--force" in capsys.readouterr().err
