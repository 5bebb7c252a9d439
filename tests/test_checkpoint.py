"""Checkpoint loading: our format, foreign wrappers, strict errors, refusals, and the CLI's exit codes."""
import os
import subprocess
import sys

import pytest
import torch
from conftest import randomize_batchnorm

from tinyio_export import (
    CheckpointError,
    RResNet,
    TinyIO,
    TinyIOConfig,
    load_checkpoint,
    reparameterize,
    save_checkpoint,
)
from tinyio_export.cli import main
from tinyio_export.nets import RResNetConfig

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(2, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)


def _same_outputs(a, b):
    x = torch.randn(2, 6, 200, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        return torch.allclose(a.eval()(x), b.eval()(x), atol=1e-6)


def test_round_trip_of_our_format(tmp_path):
    model = randomize_batchnorm(TinyIO(SMALL)).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, provenance={"note": "test"})
    ckpt = load_checkpoint(path)
    assert ckpt.config == SMALL and ckpt.form == "train" and ckpt.provenance["note"] == "test"
    assert len(ckpt.sha256) == 64 and not ckpt.model.training
    assert _same_outputs(model, ckpt.model)
    deploy_path = save_checkpoint(tmp_path / "d.pt", reparameterize(model))
    deployed = load_checkpoint(deploy_path)
    assert deployed.form == "deploy" and _same_outputs(model, deployed.model)
    assert not list(tmp_path.glob(".*.tmp"))  # atomic: nothing left behind


@pytest.mark.parametrize(
    "wrap", ["bare", "model_state_dict", "state_dict", "model", "net", "module_prefix", "compiled"]
)
def test_foreign_wrappers_and_prefixes_with_inferred_config(tmp_path, wrap):
    model = randomize_batchnorm(TinyIO(SMALL)).eval()
    sd = model.state_dict()
    if wrap == "module_prefix":
        obj = {"module." + k: v for k, v in sd.items()}
    elif wrap == "compiled":
        obj = {"state_dict": {"_orig_mod." + k: v for k, v in sd.items()}, "epoch": 3}
    elif wrap == "bare":
        obj = sd
    else:
        obj = {wrap: sd, "optimizer": {"lr": 1e-4}}
    torch.save(obj, tmp_path / "f.pth")
    ckpt = load_checkpoint(tmp_path / "f.pth")
    assert ckpt.config == SMALL
    assert _same_outputs(model, ckpt.model)


def test_ronin_style_resnet_checkpoint_loads_as_it_is(tmp_path):
    model = randomize_batchnorm(RResNet()).eval()
    torch.save({"model_state_dict": model.state_dict(), "epoch": 10}, tmp_path / "ronin.pt")
    ckpt = load_checkpoint(tmp_path / "ronin.pt")
    assert ckpt.config == RResNetConfig() and ckpt.form == "train"
    assert _same_outputs(model, ckpt.model)


def test_inference_of_a_deploy_state_dict(tmp_path):
    deploy = reparameterize(TinyIO(SMALL).eval())
    torch.save(deploy.state_dict(), tmp_path / "d.pt")
    ckpt = load_checkpoint(tmp_path / "d.pt")
    assert ckpt.form == "deploy" and ckpt.config == SMALL


def test_strict_loading_lists_missing_unexpected_and_misshapen_keys(tmp_path):
    model = TinyIO(SMALL)
    sd = model.state_dict()
    sd.pop("end.conv1.conv.weight")
    sd["extra.weight"] = torch.zeros(1)
    sd["head.fc.3.weight"] = torch.zeros(3, 3)
    torch.save({"format": "tinyio-export.checkpoint", "config": {**SMALL.__dict__, "arch": "tinyio"}, "form": "train",
                "state_dict": sd}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(tmp_path / "bad.pt")
    message = str(err.value)
    assert "missing: end.conv1.conv.weight" in message
    assert "unexpected: extra.weight" in message
    assert "wrong shape: head.fc.3.weight (3, 3) != (16, 16)" in message
    assert "\n" not in message


def test_a_checkpoint_of_another_config_is_refused(tmp_path):
    save_checkpoint(tmp_path / "small.pt", TinyIO(SMALL))
    obj = torch.load(tmp_path / "small.pt", weights_only=True)
    obj["config"]["end_width"] = 32
    torch.save(obj, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="weights do not fit the model"):
        load_checkpoint(tmp_path / "other.pt")


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_a_code_running_pickle_is_refused(tmp_path):
    torch.save({"state_dict": TinyIO(SMALL).state_dict(), "hook": _Evil()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="refused: loading it would run code"):
        load_checkpoint(tmp_path / "evil.pt")


def test_truncated_and_non_checkpoint_files(tmp_path):
    save_checkpoint(tmp_path / "ok.pt", TinyIO(SMALL))
    data = (tmp_path / "ok.pt").read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "text.pt").write_text("hello, not a checkpoint")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    torch.save({"weights": {"a": 1}}, tmp_path / "nodict.pt")
    for name, pattern in [("trunc.pt", "truncated or corrupt"), ("text.pt", "not a checkpoint \\(neither"),
                          ("list.pt", "not a checkpoint"), ("nodict.pt", "no state_dict found"),
                          ("missing.pt", "no such checkpoint file")]:
        with pytest.raises(CheckpointError, match=pattern):
            load_checkpoint(tmp_path / name)


def test_non_finite_weights_are_refused(tmp_path):
    model = TinyIO(SMALL)
    with torch.no_grad():
        model.head.fc[0].weight[0, 0] = float("nan")
    torch.save(model.state_dict(), tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match="non-finite weights in head.fc.0.weight"):
        load_checkpoint(tmp_path / "nan.pt")


def test_cli_gives_one_line_and_exit_2_without_traceback(tmp_path):
    (tmp_path / "trunc.pt").write_bytes(b"PK\x03\x04 garbage")
    proc = subprocess.run([sys.executable, "-m", "tinyio_export", "profile", str(tmp_path / "trunc.pt")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "not a readable checkpoint" in proc.stderr


def test_fuse_command_writes_a_deploy_checkpoint(tmp_path, capsys):
    src = save_checkpoint(tmp_path / "train.pt", randomize_batchnorm(TinyIO(SMALL)).eval())
    assert main(["fuse", str(src), "--out", str(tmp_path / "deploy.pt")]) == 0
    deployed = load_checkpoint(tmp_path / "deploy.pt")
    assert deployed.form == "deploy" and deployed.provenance["source_sha256"] == load_checkpoint(src).sha256
    assert _same_outputs(load_checkpoint(src).model, deployed.model)
    assert main(["fuse", str(src), "--out", str(tmp_path / "deploy.pt")]) == 2  # exists, no --force
    assert "--force" in capsys.readouterr().err
