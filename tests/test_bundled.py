"""The bundled demo checkpoint: it loads by default, fits the budget, and clearly beats standing still."""
import json

from tinyio_export import TinyIOConfig, load_checkpoint
from tinyio_export.cli import main
from tinyio_export.data.bundled import SPLITS, bundled_sequences_dir
from tinyio_export.paths import bundled_checkpoint


def test_the_bundled_checkpoint_is_the_default_and_is_small():
    ckpt = load_checkpoint()
    assert ckpt.path == bundled_checkpoint() and ckpt.config == TinyIOConfig() and ckpt.form == "train"
    assert ckpt.path.stat().st_size <= 15 * 10**6
    assert ckpt.provenance["made_by"] == "train" and ckpt.provenance["settings"]["seed"] == 0


def test_evaluate_on_the_bundled_checkpoint_beats_zero_velocity_by_half(capsys):
    data = bundled_sequences_dir("heldout")
    assert main(["evaluate", "--data", str(data), "--json"]) == 0
    model = json.loads(capsys.readouterr().out)
    assert main(["evaluate", "--baseline", "zero-velocity", "--data", str(data), "--json"]) == 0
    zero = json.loads(capsys.readouterr().out)
    assert len(model["sequences"]) == SPLITS["heldout"].sequences
    assert model["mean"]["ate"] <= 0.5 * zero["mean"]["ate"]
    assert model["mean"]["rte"] < zero["mean"]["rte"]


def test_profile_with_no_arguments_profiles_the_bundled_checkpoint(capsys):
    assert main(["profile", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["source"] == str(bundled_checkpoint())
    assert report["train"]["params"] == 3_569_451 and report["deploy"]["params"] == 2_974_411
