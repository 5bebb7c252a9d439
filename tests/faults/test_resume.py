"""`train --resume` continues a run or refuses; it never trains from scratch over an earlier one.

Fault class "half-written or lost", training (issue 15): `train --resume` with no resume state trained from scratch
and overwrote an existing `--out` (exit 0); a corrupt, random or code-carrying `.resume` gave a traceback.
"""
import pickle

import pytest
import torch
from _faults import one_line_error, run

from tinyio_export.data.simulate import simulate_dataset

QUICK = ["--epochs", "1", "--max-batches", "2", "--batch-size", "16", "--step", "50"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume-data")
    simulate_dataset(root, sequences=2, minutes=0.5, seed=3)
    return root


def _train(capsys, data, out, *extra):
    return run(capsys, "train", "--data", data, "--out", out, *QUICK, *extra)


def test_resume_without_state_refuses_and_keeps_the_existing_out(tmp_path, capsys, data):
    out = tmp_path / "model.pt"
    out.write_bytes(b"an earlier run's checkpoint")
    code, _, err = _train(capsys, data, out, "--resume")
    one_line_error(code, err, "no resume state")
    assert out.read_bytes() == b"an earlier run's checkpoint"
    code, _, err = _train(capsys, data, tmp_path / "fresh.pt", "--resume")
    one_line_error(code, err, "no resume state")
    assert not (tmp_path / "fresh.pt").exists()


def test_an_existing_out_or_resume_state_needs_resume_or_force(tmp_path, capsys, data):
    out = tmp_path / "model.pt"
    (tmp_path / "model.pt.resume").write_bytes(b"state of a run in progress")
    code, _, err = _train(capsys, data, out)
    one_line_error(code, err, "model.pt.resume exists; pass --force")
    assert not out.exists()


def test_a_resumed_run_continues_and_force_starts_over(tmp_path, capsys, data):
    out = tmp_path / "model.pt"
    code, _, err = _train(capsys, data, out)
    assert code == 0, err
    code, _, err = run(capsys, "train", "--data", data, "--out", out, *QUICK[2:], "--epochs", "2", "--resume")
    assert code == 0 and "resuming from" in err, err
    code, _, err = _train(capsys, data, out, "--force")
    assert code == 0, err


class _RunsCode:
    def __reduce__(self):
        return (print, ("this ran",))


@pytest.mark.parametrize("kind", ["truncated", "random", "code", "wrong fields", "not a dict"])
def test_an_unusable_resume_state_exits_2_in_one_line(tmp_path, capsys, data, kind):
    out = tmp_path / "model.pt"
    code, _, err = _train(capsys, data, out)
    assert code == 0, err
    state = tmp_path / "model.pt.resume"
    if kind == "truncated":
        state.write_bytes(state.read_bytes()[:2000])
    elif kind == "random":
        state.write_bytes(bytes(range(256)) * 50)
    elif kind == "code":
        with open(state, "wb") as handle:
            pickle.dump({"settings": _RunsCode()}, handle)
    elif kind == "wrong fields":
        torch.save({"settings": {}, "model": {}, "state": {"epoch": "one"}}, state)
    else:
        torch.save([1, 2, 3], state)
    before = out.read_bytes()
    code, out_text, err = run(capsys, "train", "--data", data, "--out", out, *QUICK[2:], "--epochs", "2", "--resume")
    one_line_error(code, err, "model.pt.resume: not a")
    assert "this ran" not in out_text + err and out.read_bytes() == before
