"""Speed calibration: the gain is folded exactly into the last layer, fitted by least squares on waypoint
distances (scale-equivariant, idempotent), and the command writes a checkpoint that predicts gain x before."""
import json

import numpy as np
import pytest
import torch
from test_waypoint_training import write_sim_log

from tinyio_export.checkpoint import load_checkpoint
from tinyio_export.cli import main as cli_main
from tinyio_export.data.training_set import find_sources
from tinyio_export.evaluate import torch_predictor
from tinyio_export.nets import RResNet, TinyIOConfig, build_model
from tinyio_export.speed_gain import SpeedGainError, apply_speed_gain, chord_lengths, fit_speed_gain


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("gain") / "floor"
    for seed in (50, 51):
        write_sim_log(root / f"w{seed}.txt.gz", seed=seed, map_yaw=0.3, seconds=30.0)
    return root


@pytest.mark.parametrize("model", [build_model(TinyIOConfig(stem_width=8, stage_widths=(8, 8, 16),
                                                            stage_depths=(1, 1, 1), end_width=16)).eval(),
                                   RResNet().eval()], ids=["tinyio", "r-resnet"])
def test_the_gain_scales_the_output_exactly(model):
    x = torch.randn(3, 6, 200)
    with torch.no_grad():
        before = model(x)
        after = apply_speed_gain(model, 1.37)(x)
    torch.testing.assert_close(after, 1.37 * before, rtol=1e-5, atol=1e-6)


def test_the_fit_is_least_squares_scale_equivariant_and_idempotent(logs):
    walks = find_sources([logs]).walks
    predict = torch_predictor(load_checkpoint().model)
    fit = fit_speed_gain(predict, walks)
    d, d_hat = map(np.concatenate, zip(*(chord_lengths(predict, w, 200, 10, 200.0) for w in walks)))
    assert fit["gain"] == pytest.approx(float(d @ d_hat / (d_hat @ d_hat)))
    assert fit["distances"] == d.size > 4 and fit["ratio_before"] == pytest.approx(d_hat.sum() / d.sum())
    half = fit_speed_gain(lambda x: 0.8 * predict(x), walks)
    assert half["gain"] == pytest.approx(fit["gain"] / 0.8, rel=1e-6)
    assert fit_speed_gain(lambda x: fit["gain"] * predict(x), walks)["gain"] == pytest.approx(1.0, rel=1e-6)
    with pytest.raises(SpeedGainError, match="outside"):
        fit_speed_gain(lambda x: 10.0 * predict(x), walks)
    with pytest.raises(SpeedGainError, match="nothing to calibrate"):
        fit_speed_gain(lambda x: np.zeros((len(x), 2)), walks)


def test_the_command_writes_a_checkpoint_that_predicts_gain_times_before(logs, tmp_path, capsys):
    out = tmp_path / "cal.pt"
    assert cli_main(["calibrate-speed", "models/tinyio/tinyio_demo.pt", "--data", str(logs), "--out", str(out),
                     "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    before, after = load_checkpoint().model, load_checkpoint(out).model
    x = torch.randn(2, 6, 200)
    with torch.no_grad():
        torch.testing.assert_close(after(x), fit["gain"] * before(x), rtol=1e-5, atol=1e-6)
    assert load_checkpoint(out).provenance["speed_gain"]["gain"] == fit["gain"]
    assert cli_main(["calibrate-speed", "models/tinyio/tinyio_demo.pt", "--data", str(logs), "--out",
                     str(out)]) == 2  # exists, no --force


def test_the_command_needs_waypoint_walks(tmp_path):
    (tmp_path / "empty").mkdir()
    assert cli_main(["calibrate-speed", "models/tinyio/tinyio_demo.pt", "--data", str(tmp_path / "empty"),
                     "--out", str(tmp_path / "c.pt")]) == 2
