"""Fault class: checkpoints are read as what they are (RoNIN's run layout, our format, garbage), config first."""
import json
import subprocess
import sys

import pytest
import torch
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export import CheckpointError, RResNet, TinyIO, TinyIOConfig, load_checkpoint, save_checkpoint
from tinyio_export.checkpoint import FORMAT_NAME
from tinyio_export.nets import RResNetConfig, config_to_dict

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(2, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)


def ronin_run(root, window=400, config_beside=False, config=True):
    """A RoNIN training run exactly as `ronin_resnet.py train` leaves it: config.json in the run folder and
    {'model_state_dict', 'optimizer_state_dict', 'epoch'} in checkpoints/checkpoint_latest.pt."""
    net = RResNet(RResNetConfig(window=window)).eval()
    optimizer = torch.optim.Adam(net.parameters(), 1e-4)
    (root / "checkpoints").mkdir(parents=True)
    path = root / "checkpoints" / "checkpoint_latest.pt"
    torch.save({"model_state_dict": net.state_dict(), "optimizer_state_dict": optimizer.state_dict(), "epoch": 7},
               path)
    args = {"type": "train", "arch": "resnet18", "window_size": window, "step_size": 10, "batch_size": 128,
            "epochs": 10000, "lr": 1e-4, "out_dir": str(root), "cache_path": None, "max_ori_error": 20.0}
    if config:
        (path.parent if config_beside else root).joinpath("config.json").write_text(json.dumps(args))
    return path, net


@pytest.mark.parametrize("beside", [False, True])
def test_ronin_run_config_gives_the_window(tmp_path, beside):
    path, net = ronin_run(tmp_path / "run", window=400, config_beside=beside)
    ckpt = load_checkpoint(path)
    assert ckpt.config.window == 400 and ckpt.config.head_in_dim == 13
    x = torch.randn(2, 6, 400)
    with torch.no_grad():
        assert torch.equal(ckpt.model(x), net(x))


def test_ambiguous_window_is_refused_naming_the_candidates(tmp_path, cli):
    path, _ = ronin_run(tmp_path / "run", window=400, config=False)
    with pytest.raises(CheckpointError, match="ambiguous.*385-416.*--window"):
        load_checkpoint(path)
    code, _, err = cli("profile", path)
    assert code == 2 and one_line_error(err) and "385-416" in err
    code, out, err = cli("fuse", path, "--window", 400, "--out", tmp_path / "deploy.pt")
    assert code == 0, err
    assert load_checkpoint(tmp_path / "deploy.pt").config.window == 400
    code, _, err = cli("fuse", path, "--window", 200, "--out", tmp_path / "other.pt")
    assert code == 2 and one_line_error(err) and "does not fit" in err and "385-416" in err


def test_default_window_stays_the_papers(tmp_path):
    path, _ = ronin_run(tmp_path / "run", window=200, config=False)
    assert load_checkpoint(path).config.window == 200


@pytest.mark.parametrize("value", ["\"400\"", "0", "1e9", "null"])
def test_bad_window_size_in_config_json_is_one_line(tmp_path, cli, value):
    path, _ = ronin_run(tmp_path / "run", window=400)
    text = (tmp_path / "run" / "config.json").read_text().replace('"window_size": 400', f'"window_size": {value}')
    (tmp_path / "run" / "config.json").write_text(text)
    code, _, err = cli("profile", path)
    assert code == 2 and one_line_error(err) and "window_size" in err


def test_our_config_and_a_contradicting_window(tmp_path, cli):
    save_checkpoint(tmp_path / "m.pt", TinyIO(SMALL))
    code, _, err = cli("fuse", tmp_path / "m.pt", "--window", 400, "--out", tmp_path / "d.pt")
    assert code == 2 and one_line_error(err) and "contradicts" in err


def test_what_we_write_reads_in_ronins_test_path(tmp_path):
    net = RResNet().eval()
    save_checkpoint(tmp_path / "ours.pt", net)
    checkpoint = torch.load(tmp_path / "ours.pt", map_location=lambda storage, location: storage)
    fresh = RResNet()  # RoNIN: network = get_model(arch); network.load_state_dict(checkpoint['model_state_dict'])
    fresh.load_state_dict(checkpoint["model_state_dict"])
    assert checkpoint["format"] == FORMAT_NAME and checkpoint["state_dict"].keys() == fresh.state_dict().keys()
    # one dict under two keys is stored once
    torch.save({"state_dict": net.state_dict()}, tmp_path / "one_key.pt")
    assert (tmp_path / "ours.pt").stat().st_size < 1.02 * (tmp_path / "one_key.pt").stat().st_size


def _ours(model, **changes):
    payload = {"format": FORMAT_NAME, "format_version": 1, "arch": model.config.arch,
               "config": config_to_dict(model.config), "form": "train",
               "state_dict": dict(model.state_dict())}
    payload.update(changes)
    return payload


def _bad_checkpoints(tmp_path):
    model = TinyIO(SMALL)
    sd = dict(model.state_dict())
    cases = {}
    cases["marker without state_dict"] = ({k: v for k, v in _ours(model).items() if k != "state_dict"},
                                          "format marker but no state_dict")
    cases["non-tensor value"] = (_ours(model, state_dict={**sd, "stem.conv3.conv.weight": [1.0, 2.0]}),
                                 "is a list, not a tensor")
    cases["non-tensor in RoNIN's wrapper"] = ({"model_state_dict": {**sd, "head.fc.0.bias": 3}, "epoch": 1},
                                              "is a int, not a tensor")
    cases["negative width"] = (_ours(model, config=dict(config_to_dict(SMALL), stage_widths=[8, -16])),
                               "stage_widths[1] = -16 is out of bounds")
    flat = {**sd, "stem.conv3.conv.weight": sd["stem.conv3.conv.weight"].flatten()}
    cases["1-D tensor where 3-D belongs"] = (flat, "expected a 3-D tensor")
    zero = {**sd, "stages.0.0.attn.fc1.weight": torch.zeros(0, 8, 1), "stages.0.0.attn.fc1.bias": torch.zeros(0)}
    cases["zero-width DPAA"] = (zero, "zero-width layer")
    cases["zero DPAA reduction in config"] = (_ours(model, config=dict(config_to_dict(SMALL), dpaa_reduction=0)),
                                              "dpaa_reduction = 0 is out of bounds")
    cases["string config"] = (_ours(model, config="tinyio"), "config is a str")
    paths = {}
    for name, (obj, words) in cases.items():
        path = tmp_path / (name.replace(" ", "_").replace("'", "") + ".pt")
        torch.save(obj, path)
        paths[name] = (path, words)
    return paths


def test_malformed_checkpoints_exit_2_in_one_line(tmp_path, cli):
    for name, (path, words) in _bad_checkpoints(tmp_path).items():
        code, _, err = cli("profile", path)
        assert code == 2 and one_line_error(err), (name, err)
        assert words in err, (name, err)


def test_random_bytes_are_not_a_checkpoint_and_code_is_refused(tmp_path, cli):
    (tmp_path / "random.pt").write_bytes(torch.randint(0, 256, (4096,), dtype=torch.uint8).numpy().tobytes())

    class Runs:
        def __reduce__(self):
            return (print, ("this would run",))

    torch.save({"state_dict": Runs()}, tmp_path / "code.pt")
    code, _, err = cli("profile", tmp_path / "random.pt")
    assert code == 2 and one_line_error(err) and "not a checkpoint" in err and "run code" not in err
    code, _, err = cli("profile", tmp_path / "code.pt")
    assert code == 2 and one_line_error(err) and "would run code" in err
    code, _, err = cli("profile", tmp_path)
    assert code == 2 and one_line_error(err) and "is a directory" in err


MEASURE = """
import sys
from tinyio_export.checkpoint import CheckpointError, load_checkpoint
def status(key):  # kB; VmHWM is this process's peak RSS (getrusage's ru_maxrss survives exec from a big parent)
    return int(next(ln for ln in open('/proc/self/status') if ln.startswith(key)).split()[1])
before = status('VmRSS:')
try:
    load_checkpoint(sys.argv[1])
    print("loaded")
except CheckpointError as exc:
    print((status('VmHWM:') - before) // 1024, str(exc))
"""


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc/self/status")
@pytest.mark.parametrize("width", [4096, 16384])
def test_huge_config_is_refused_before_building(tmp_path, width):
    # a small checkpoint whose config claims huge widths: 4096 took 4.8 GB before it was refused, 16384 crashed
    model = TinyIO(SMALL)
    cfg = dict(config_to_dict(SMALL), stem_width=width, stage_widths=[width, width], end_width=width)
    torch.save(_ours(model, config=cfg), tmp_path / "huge.pt")
    out = subprocess.run([sys.executable, "-c", MEASURE, str(tmp_path / "huge.pt")], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    grown_mb, message = out.split(" ", 1)
    assert "weights do not fit the model" in message and "wrong shape" in message
    assert int(grown_mb) < 200, f"refusing took {grown_mb} MB"
