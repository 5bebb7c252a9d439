"""A corrupt cached `data.hdf5` of the bundled splits is simulated again, or named with the fix.

Fault class "a corrupt cache" (issue 21): a corrupted cached `data.hdf5` (~/.cache/tinyio-export) made every
default export and verify exit 2 with no hint that deleting the cache fixes it. Each test uses its own cache
(`TINYIO_CACHE_DIR`), so the shared one is never touched.
"""
import os

import numpy as np
import pytest
import torch
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export import TinyIO, TinyIOConfig, save_checkpoint
from tinyio_export.data import bundled
from tinyio_runtime.ronin import load_sequences

pytest.importorskip("h5py")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TINYIO_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(bundled, "_VERIFIED", {}, raising=False)  # a fresh process's view of the cache
    return tmp_path / "cache"


def _forget():
    """What a new process knows of the cache: nothing checked yet."""
    getattr(bundled, "_VERIFIED", {}).clear()


def _first_hdf5(split_dir):
    return sorted(split_dir.rglob("data.hdf5"))[0]


@pytest.mark.parametrize("damage", ["garbage", "truncated", "one byte"])
def test_a_corrupt_data_file_is_simulated_again(cache, capsys, damage):
    split = bundled.bundled_sequences_dir("calib")
    clean = [s.features.copy() for s in load_sequences(split)]
    path = _first_hdf5(split)
    data = bytearray(path.read_bytes())
    if damage == "garbage":
        data = bytearray(b"not an hdf5 file")
    elif damage == "truncated":
        data = data[: len(data) // 2]
    else:  # still a valid HDF5 file, one value changed: only the hashes can tell
        data[-200] ^= 0x01
    path.write_bytes(bytes(data))
    _forget()
    again = bundled.bundled_sequences_dir("calib")
    assert again == split and "is unusable" in capsys.readouterr().err
    reread = [s.features for s in load_sequences(again)]
    assert all(np.array_equal(a, b) for a, b in zip(clean, reread))
    assert not [p for p in split.parent.iterdir() if ".old-" in p.name or p.name.startswith(f".{split.name}.")
                and not p.name.endswith(".lock")]


def test_a_cache_that_cannot_be_rebuilt_names_the_fix(cache, monkeypatch):
    split = bundled.bundled_sequences_dir("calib")
    _first_hdf5(split).write_bytes(b"garbage")
    _forget()

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(bundled, "simulate_dataset", refuse)
    with pytest.raises(OSError, match=f"delete {split}"):
        bundled.bundled_sequences_dir("calib")


def test_a_default_evaluate_survives_a_corrupt_cache(cache, tmp_path, cli):
    """The command that reads the bundled held-out split by default runs on a rebuilt split."""
    config = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(1, 1), stage_strides=(2, 2),
                          end_width=16, head_transition=8, head_fc=16, dpaa_reduction=4)
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "small.pt", TinyIO(config).eval())
    split = bundled.bundled_sequences_dir("heldout")
    _first_hdf5(split).write_bytes(b"garbage")
    _forget()
    code, out, err = cli("evaluate", ckpt, "--json")
    assert code == 0, err
    assert "simulating it again" in err and "Traceback" not in err
    assert os.path.getsize(_first_hdf5(split)) > 1000
