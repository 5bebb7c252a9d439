"""Fault class: the words of a refusal say what is wrong (one line, exit 2), for inputs read as JSON or paths."""
import json

import pytest
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export.export.manifest import SCHEMA
from tinyio_export.paths import bundled_checkpoint


def _manifest(folder, text):
    folder.mkdir()
    (folder / "manifest.json").write_text(text)
    return folder


@pytest.mark.parametrize("name, text, words", [
    ("nested", '{"schema": %s, "artifacts": %s}' % (json.dumps(SCHEMA), "[" * 100000 + "]" * 100000),
     "nested too deeply"),
    ("failed_not_a_list", json.dumps({"schema": SCHEMA, "artifacts": [], "failed": "x", "skipped": 3}),
     "failed is not a list"),
])
def test_manifests_verify_cannot_read(tmp_path, cli, name, text, words):
    folder = _manifest(tmp_path / name, text)
    code, _, err = cli("verify", bundled_checkpoint(), folder)
    assert code == 2 and one_line_error(err) and words in err, err


def test_missing_data_says_no_such(tmp_path, cli):
    code, _, err = cli("evaluate", "--baseline", "zero-velocity", "--data", tmp_path / "foo.hdf5")
    assert code == 2 and one_line_error(err) and "no such" in err


def test_random_bytes_as_checkpoint_in_every_command(tmp_path, cli):
    (tmp_path / "r.pt").write_bytes(bytes(range(256)) * 8)
    for argv in (("profile", tmp_path / "r.pt"), ("fuse", tmp_path / "r.pt", "--out", tmp_path / "d.pt"),
                 ("evaluate", tmp_path / "r.pt")):
        code, _, err = cli(*argv)
        assert code == 2 and one_line_error(err) and "not a checkpoint" in err and "run code" not in err, argv
