"""FLOPs, MACs, params and peak memory, against exact figures and an independent closed-form count."""
import json
import subprocess
import sys

import pytest

from tinyio_export import RResNet, TinyIO, TinyIOConfig, reparameterize
from tinyio_export.cli import main
from tinyio_export.profile import profile_model


def closed_form_tinyio_deploy_macs(c: TinyIOConfig) -> tuple[int, int]:
    """Conv/linear MACs and DPAA pool FLOPs of the deploy form, from the layout alone (no torch)."""
    macs = pools = 0
    length = c.window
    macs += c.stem_width * length * c.in_channels * 3
    if c.stem_pool:
        length = (length - 1) // 2 + 1
    c_in = c.stem_width
    for width, depth, stride in zip(c.stage_widths, c.stage_depths, c.stage_strides):
        for i in range(depth):
            s = stride if i == 0 else 1
            length = (length - 1) // s + 1
            macs += width * length * c_in * 3
            if c.use_dpaa:
                hidden = max(1, width // c.dpaa_reduction)
                macs += 2 * (hidden * width + width * hidden)  # W1, W2 on the avg and the max path
                macs += length * 2 * c.dpaa_kernel  # temporal conv, 2 -> 1 channels
                pools += 2 * width * (length + 1)  # thop: (kernel + 1) per output of each adaptive pool
            c_in = width
    macs += c.end_width * length * c_in * 3
    macs += c.head_transition * length * c.end_width
    macs += c.head_fc * c.head_transition * length + c.head_fc * c.head_fc + c.out_dim * c.head_fc
    return macs, pools


@pytest.mark.parametrize("config", [TinyIOConfig(), TinyIOConfig(use_dpaa=False),
                                    TinyIOConfig(stage_widths=(16, 32), stage_depths=(2, 2), stage_strides=(2, 1))])
def test_deploy_flops_match_an_independent_count(config):
    prof = profile_model(reparameterize(TinyIO(config).eval()))
    macs, pools = closed_form_tinyio_deploy_macs(config)
    assert prof.macs == macs
    assert prof.flops == macs + pools


def test_exact_figures_of_the_paper_layouts():
    train = profile_model(TinyIO().eval())
    deploy = profile_model(reparameterize(TinyIO().eval()))
    assert (train.params, deploy.params) == (3_569_451, 2_974_411)
    assert deploy.macs == 26_086_228
    assert deploy.flops == 26_175_988  # paper: 26.194 M
    assert (
        profile_model(reparameterize(TinyIO(TinyIOConfig(use_dpaa=False)).eval())).flops == 26_018_560
    )  # paper 26.019 M
    rresnet = profile_model(RResNet().eval())
    assert rresnet.flops == 38_252_032  # thop's figure for RoNIN's ResNet1D-18, as in the paper
    assert rresnet.params == 4_634_882
    # Peak memory: parameter + buffer bytes plus the activation peak.
    assert deploy.param_bytes == 2_974_411 * 4
    assert deploy.peak_memory_mb == pytest.approx((deploy.param_bytes + deploy.activation_peak_bytes) / 2**20)
    # Stem conv output and its ReLU (48 x 200 floats each) are the largest pair alive at once.
    assert deploy.activation_peak_bytes == 2 * 48 * 200 * 4


def test_profile_json_and_budget_exit_codes(tmp_path, capsys):
    assert main(["profile", "--arch", "tinyio", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["train"]) >= {"params", "flops", "macs", "peak_memory_mb"}
    assert report["deploy"]["params"] == 2_974_411 and report["within_budget"] is True
    assert report["paper"]["deploy"]["params"] == 2_975_000
    tight = tmp_path / "budget.toml"
    tight.write_text('[limits]\nparams = 2_900_000\nflops = 37_595_500\npeak_memory_mb = 22.679\n')
    assert main(["profile", "--arch", "tinyio", "--budget", str(tight)]) == 1
    out = capsys.readouterr().out
    assert "OVER BUDGET" in out and "within budget" not in out
    (tmp_path / "bad.toml").write_text("[limits]\nparams = 1\n")
    assert main(["profile", "--arch", "tinyio", "--budget", str(tmp_path / "bad.toml")]) == 2
    assert "lacks flops" in capsys.readouterr().err


def test_rresnet_profile_via_the_console_script():
    out = subprocess.run([sys.executable, "-m", "tinyio_export", "profile", "--arch", "r-resnet", "--json"],
                         capture_output=True, text=True, check=True).stdout
    report = json.loads(out)
    assert report["train"]["flops"] == 38_252_032 and report["train"]["params"] == 4_634_882


def test_profile_prints_one_verdict_and_the_paper_footnotes(capsys):
    assert main(["profile", "--arch", "tinyio"]) == 0
    out = capsys.readouterr().out
    assert "within budget" in out and "OVER" not in out
    # the ratio columns against the paper's FLOPs are explained on the terminal, not only in the docs
    assert "ratio: ours / the paper's" in out and "mislabelled" in out and "docs/architecture.md" in out
    assert main(["profile", "--arch", "r-resnet"]) == 0
    assert "mislabelled" not in capsys.readouterr().out  # R-ResNet's paper figures fit its layout


@pytest.mark.parametrize("name, kind", [("tinyio.tflite", "LiteRT"), ("tinyio.int8.tflite", "LiteRT"),
                                        ("tinyio.pte", "ExecuTorch"), ("tinyio.ptl", "PyTorch Lite"),
                                        ("tinyio.mlpackage", "Core ML")])
def test_profile_refuses_other_exported_formats_by_name(tmp_path, capsys, name, kind):
    path = tmp_path / name
    if name.endswith(".mlpackage"):
        path.mkdir()
    else:
        path.write_bytes(b"\0" * 64)
    assert main(["profile", str(path)]) == 2
    err = capsys.readouterr().err
    assert kind in err and "not a checkpoint" not in err and path.with_suffix(".onnx").name in err


def test_profile_refuses_a_torchscript_module_by_name(tmp_path, capsys):
    import torch

    path = tmp_path / "tinyio.pt"
    torch.jit.script(torch.nn.Linear(2, 2)).save(str(path))
    assert main(["profile", str(path)]) == 2
    assert "a TorchScript module, not a checkpoint" in capsys.readouterr().err


def test_profile_help_names_the_exported_formats(capsys):
    with pytest.raises(SystemExit):
        main(["profile", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert ".onnx / .ort" in help_text and ".tflite" in help_text
