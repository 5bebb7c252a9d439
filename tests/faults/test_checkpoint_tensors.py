"""Checkpoints whose tensors cannot be weights are refused in one line by every command; `fuse` never writes one.

Fault class "checkpoints" (issue 21): a tensor on the `meta` device or one sparse tensor gave tracebacks (exit 1)
in `profile` and `verify`; `fuse` of a checkpoint with a negative BatchNorm `running_var` exited 0 and wrote NaN
weights; `module.`-prefixed and plain copies of one key silently collapsed into one.
"""
from pathlib import Path

import pytest
import torch
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export import TinyIO, TinyIOConfig, load_checkpoint
from tinyio_export.checkpoint import FORMAT_NAME
from tinyio_export.nets import config_to_dict

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(1, 1), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)


def _save_raw(path: Path, state_dict: dict) -> Path:
    """Our checkpoint format written with torch.save directly (save_checkpoint itself refuses such tensors)."""
    torch.save({"format": FORMAT_NAME, "config": config_to_dict(SMALL), "form": "train", "state_dict": state_dict},
               path)
    return path


def _state_dict() -> dict:
    torch.manual_seed(0)
    return dict(TinyIO(SMALL).eval().state_dict())


def _weight_key(sd: dict) -> str:
    return next(k for k in sd if k.endswith("conv.weight"))


def _tampered(kind: str) -> tuple[dict, str]:
    """A state_dict with one fault of `kind`, and the words the refusal must hold."""
    sd = _state_dict()
    key = _weight_key(sd)
    var = next(k for k in sd if k.endswith("running_var"))
    if kind == "meta":
        sd[key] = torch.empty(sd[key].shape, device="meta")
        return sd, "meta device"
    if kind == "sparse":
        sd[key] = sd[key].to_sparse()
        return sd, "sparse"
    if kind == "negative-var":
        sd[var] = sd[var].clone()
        sd[var][0] = -0.5
        return sd, "negative BatchNorm running_var"
    if kind == "nan":
        sd[key] = sd[key].clone()
        sd[key].view(-1)[3] = float("nan")
        return sd, "non-finite weights"
    if kind == "inf":
        sd[key] = sd[key].clone()
        sd[key].view(-1)[0] = float("-inf")
        return sd, "non-finite weights"
    if kind == "duplicate-prefix":
        sd = {("module." + k if k == key else k): v for k, v in sd.items()}
        sd[key] = torch.zeros_like(sd["module." + key])  # a second, different copy under the plain name
        return sd, "both name the tensor"
    raise ValueError(kind)


KINDS = ["meta", "sparse", "negative-var", "nan", "inf", "duplicate-prefix"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("command", ["profile", "fuse", "verify", "export"])
def test_every_command_refuses_the_tensors_in_one_line(tmp_path, cli, kind, command):
    sd, words = _tampered(kind)
    ckpt = _save_raw(tmp_path / "bad.pt", sd)
    args = {"profile": ["profile", ckpt],
            "fuse": ["fuse", ckpt, "--out", tmp_path / "deploy.pt"],
            "verify": ["verify", ckpt, tmp_path / "no-such-export"],
            "export": ["export", ckpt, "--out", tmp_path / "out", "--formats", "onnx", "--quiet"]}[command]
    code, _, err = cli(*args)
    assert code == 2 and one_line_error(err) and words in err, err
    assert not (tmp_path / "deploy.pt").exists() and not (tmp_path / "out").exists()


def test_fuse_never_writes_what_the_loader_would_refuse(tmp_path, cli):
    """BatchNorm statistics that are finite and non-negative but whose fold overflows float32 (gamma 1e38 over
    sqrt(0 + eps)): the deploy form would hold inf weights. Refused, nothing written; export, which uses the
    deploy form, says the same."""
    sd = _state_dict()
    bn = next(k[: -len(".running_var")] for k in sd if k.endswith("running_var"))
    sd[f"{bn}.running_var"] = torch.zeros_like(sd[f"{bn}.running_var"])
    sd[f"{bn}.weight"] = torch.full_like(sd[f"{bn}.weight"], 1e38)
    ckpt = _save_raw(tmp_path / "overflow.pt", sd)
    load_checkpoint(ckpt)  # the training form itself is finite
    code, _, err = cli("fuse", ckpt, "--out", tmp_path / "deploy.pt")
    assert code == 2 and one_line_error(err) and "deploy form" in err and "non-finite" in err, err
    assert not (tmp_path / "deploy.pt").exists()
    code, _, err = cli("export", ckpt, "--out", tmp_path / "out", "--formats", "onnx", "--quiet")
    assert code == 2 and one_line_error(err) and "deploy form" in err, err
    assert not (tmp_path / "out").exists()


def test_a_clean_checkpoint_still_fuses(tmp_path, cli):
    ckpt = _save_raw(tmp_path / "ok.pt", _state_dict())
    code, _, err = cli("fuse", ckpt, "--out", tmp_path / "deploy.pt")
    assert code == 0, err
    assert load_checkpoint(tmp_path / "deploy.pt").form == "deploy"
