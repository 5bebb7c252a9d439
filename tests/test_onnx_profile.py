"""Profiles of exported ONNX/ORT files agree with the torch profile of the deploy model."""
import json
import shutil

import numpy as np
import pytest
from conftest import randomize_batchnorm
from test_export import small_export

from tinyio_export import TinyIO, profile, reparameterize
from tinyio_export.cli import main
from tinyio_export.export.onnx import export_onnx
from tinyio_export.onnx_file import build_metadata
from tinyio_export.onnx_profile import OnnxProfileError, ort_memory, profile_file


@pytest.fixture(scope="module", params=["cpu", "cpu-int8"])
def default_onnx(tmp_path_factory, request):
    """The paper's default layout (random weights, randomized BN) exported as the export command does:
    in the fp32 file's graph form and in the int8 source's planar one."""
    tmp = tmp_path_factory.mktemp("default")
    deploy = reparameterize(randomize_batchnorm(TinyIO()).eval())
    probe = np.random.default_rng(0).normal(size=(4, 6, 200)).astype(np.float32)
    path = tmp / "tinyio.onnx"
    export_onnx(deploy, path, build_metadata(deploy.config, "0" * 64), probe, tmp, graph_form=request.param)
    return deploy, path, request.param


def test_default_layout_torch_and_onnx_profiles_agree(default_onnx):
    deploy, path, graph_form = default_onnx
    torch_profile = profile(deploy)
    onnx_profile = profile_file(path)
    assert (onnx_profile["params"], onnx_profile["flops"], onnx_profile["macs"]) == (2_974_411, 26_175_988, 26_086_228)
    assert (torch_profile.params, torch_profile.flops, torch_profile.macs) == (2_974_411, 26_175_988, 26_086_228)
    if graph_form == "cpu-int8":
        # the per-sensor stem holds its two partial sums and their sum at once: 3 x 48 x 200 floats
        assert onnx_profile["activation_peak_bytes"] == 3 * 48 * 200 * 4 > torch_profile.activation_peak_bytes
    else:
        assert onnx_profile["activation_peak_bytes"] == torch_profile.activation_peak_bytes
    assert onnx_profile["uncounted_nodes"] == [] and onnx_profile["scalar_params"] == 34  # 17 DPAAs x (alpha, beta)
    assert abs(onnx_profile["param_bytes"] - torch_profile.param_bytes) < 1024  # + a few int64 shape constants
    assert onnx_profile["opset"] == 18 and onnx_profile["metadata"]["tinyio.window"] == "200"


def test_every_exported_variant_counts_like_the_torch_deploy_model():
    from tinyio_export import load_checkpoint

    _, ckpt, _, out, manifest = small_export()
    expected = profile(reparameterize(load_checkpoint(ckpt).model))
    for name in ("tinyio.onnx", "tinyio.mobile.onnx", "tinyio.int8.onnx", "tinyio.fp16.onnx", "tinyio.ort"):
        got = profile_file(out / name)
        assert (got["params"], got["flops"], got["macs"]) == (expected.params, expected.flops, expected.macs), name
    ort_profile = profile_file(out / "tinyio.ort")
    assert ort_profile["format"] == "ort" and ort_profile["counted_from"].startswith("tinyio.onnx")
    assert ort_profile["inputs"][0]["name"] == "imu" and "tinyio.step" in ort_profile["metadata"]


def test_ort_without_a_sibling_and_unreadable_files(tmp_path):
    out = small_export()[3]
    lone = tmp_path / "lone.ort"
    shutil.copyfile(out / "tinyio.ort", lone)
    got = profile_file(lone)
    assert (
        got["params"] is None and "no sibling .onnx" in got["counted_from"] and got["outputs"][0]["name"] == "velocity"
    )
    (tmp_path / "junk.onnx").write_bytes(b"\x00garbage")
    with pytest.raises(OnnxProfileError):
        profile_file(tmp_path / "junk.onnx")
    with pytest.raises(FileNotFoundError):
        profile_file(tmp_path / "missing.onnx")


def test_ort_memory_in_a_fresh_process():
    mem = ort_memory(small_export()[3] / "tinyio.onnx", runs=5)
    assert mem["runs"] == 5 and mem["peak_rss_mb"] > 10
    assert mem["session_mb"] is not None and mem["after_runs_mb"] >= 0


def test_cli_profile_dispatches_on_the_suffix(capsys, tmp_path):
    out = small_export()[3]
    assert main(["profile", str(out / "tinyio.onnx"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["format"] == "onnx" and report["within_budget"] and report["ort_memory"]["runs"] == 20
    assert "limit_mb" in report["ort_memory"] and report["budget"]["params"]["ok"]
    assert report["ort_memory"]["judged"] is False
    assert main(["profile", str(out / "tinyio.ort")]) == 0
    text = capsys.readouterr().out
    assert "counted on tinyio.onnx" in text and "ONNX Runtime (fresh process" in text
    assert "within budget" in text and "OVER" not in text and "mislabelled" in text
    (tmp_path / "junk.onnx").write_bytes(b"junk")
    assert main(["profile", str(tmp_path / "junk.onnx")]) == 2
    assert main(["profile", str(tmp_path / "missing.ort")]) == 2


def test_onnx_profile_has_one_verdict_when_ort_memory_exceeds_the_peak_limit(capsys, tmp_path):
    """ONNX Runtime's RSS (arena, kernels) above the budget's peak memory is shown, not a second verdict."""
    path = small_export()[3] / "tinyio.onnx"
    analytic = profile_file(path)["peak_memory_mb"]
    budget = tmp_path / "budget.toml"  # the analytic peak fits, the measured RSS growth (tens of MB) does not
    budget.write_text(f"[limits]\nparams = 1e9\nflops = 1e12\npeak_memory_mb = {analytic * 1.05}\n")
    assert main(["profile", str(path), "--budget", str(budget), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["within_budget"] and report["ort_memory"]["within_limit"] is False  # the case this is about
    assert main(["profile", str(path), "--budget", str(budget)]) == 0
    text = capsys.readouterr().out
    assert "within budget" in text and "OVER" not in text and "not judged by the budget" in text
    budget.write_text(f"[limits]\nparams = 1e9\nflops = 1e12\npeak_memory_mb = {analytic * 0.5}\n")
    assert main(["profile", str(path), "--budget", str(budget)]) == 1
    text = capsys.readouterr().out
    assert "OVER BUDGET" in text and "within budget" not in text
