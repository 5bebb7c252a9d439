"""Outputs never destroy inputs: an output that is, contains or lies inside an input is refused before any work.

Fault class "inputs destroyed" (issue 21): `export d/my.pt --out d --force` deleted the checkpoint and everything
in `d`, exit 0; `verify CKPT A --junit A/tinyio.onnx` (and `--report A/manifest.json`) overwrote the file it had
just verified, exit 0; `tinyio-reckon m.onnx --out m.onnx` overwrote the model, and `--out` = the recording
overwrote the recording. One rule (`tinyio_runtime.overlap`, raised as `writes.refuse_overlaps`) for every command.
"""
import os
from pathlib import Path

import pytest
import torch
from _faults import one_line_error, run

from tinyio_export import TinyIO, save_checkpoint
from tinyio_runtime.cli import main as reckon_main

SMALL = dict(stem_width=8, stage_widths=(8, 16), stage_depths=(1, 1), stage_strides=(2, 2), end_width=16,
             head_transition=8, head_fc=16, dpaa_reduction=4)


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file below `folder` with its bytes (what must survive a refused command)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def ckpt_in_folder(tmp_path):
    """d/my.pt (a small checkpoint) and a note beside it: a folder someone keeps their inputs in."""
    from tinyio_export.nets import TinyIOConfig

    folder = tmp_path / "d"
    folder.mkdir()
    torch.manual_seed(0)
    save_checkpoint(folder / "my.pt", TinyIO(TinyIOConfig(**SMALL)).eval())
    (folder / "notes.txt").write_text("keep me\n")
    return folder


def test_export_into_the_folder_holding_its_checkpoint_is_refused(ckpt_in_folder, capsys):
    before = _tree(ckpt_in_folder)
    code, _, err = run(capsys, "export", ckpt_in_folder / "my.pt", "--out", ckpt_in_folder, "--force", "--quiet",
                       "--formats", "onnx")
    one_line_error(code, err, "contains the checkpoint")
    assert _tree(ckpt_in_folder) == before


@pytest.mark.parametrize("command", ["export", "deploy"])
def test_an_out_inside_the_data_or_equal_to_the_checkpoint_is_refused(ckpt_in_folder, tmp_path, capsys, command):
    data = tmp_path / "data"
    data.mkdir()
    flag = "--calib" if command == "export" else "--data"
    code, _, err = run(capsys, command, ckpt_in_folder / "my.pt", "--out", data / "out", flag, data, "--force")
    one_line_error(code, err, "lies inside the")
    assert list(data.iterdir()) == []
    code, _, err = run(capsys, command, ckpt_in_folder / "my.pt", "--out", ckpt_in_folder / "my.pt", "--force")
    one_line_error(code, err, "is the checkpoint")


@pytest.mark.parametrize("flag, name", [("--junit", "tinyio.onnx"), ("--report", "manifest.json"),
                                        ("--junit", "sub/verify.xml")])
def test_verify_never_writes_into_the_folder_it_checks(ckpt_in_folder, tmp_path, capsys, flag, name):
    art = tmp_path / "A"
    (art / "sub").mkdir(parents=True)
    for file in ("tinyio.onnx", "manifest.json"):
        (art / file).write_bytes(b"the verified bytes")
    before = _tree(art)
    code, _, err = run(capsys, "verify", ckpt_in_folder / "my.pt", art, flag, art / name)
    one_line_error(code, err, "the artifact folder it checks")
    assert _tree(art) == before


def test_verify_reports_may_not_overwrite_the_checkpoint_or_each_other(ckpt_in_folder, tmp_path, capsys):
    art = tmp_path / "A"
    art.mkdir()
    code, _, err = run(capsys, "verify", ckpt_in_folder / "my.pt", art, "--report", ckpt_in_folder / "my.pt")
    one_line_error(code, err, "is the checkpoint")
    code, _, err = run(capsys, "verify", ckpt_in_folder / "my.pt", art, "--junit", tmp_path / "r.txt", "--report",
                       tmp_path / "r.txt")
    one_line_error(code, err, "two outputs must not overlap")


@pytest.mark.parametrize("command", ["fuse", "calibrate-speed"])
def test_a_checkpoint_command_never_overwrites_its_checkpoint(ckpt_in_folder, capsys, command):
    before = _tree(ckpt_in_folder)
    extra = ["--data", ckpt_in_folder] if command == "calibrate-speed" else []
    code, _, err = run(capsys, command, ckpt_in_folder / "my.pt", "--out", ckpt_in_folder / "my.pt", "--force", *extra)
    one_line_error(code, err, "--out")
    assert "must not be, contain or lie inside an input" in err
    assert _tree(ckpt_in_folder) == before


def test_a_symlink_or_hard_link_to_an_input_is_the_input(ckpt_in_folder, tmp_path, capsys):
    link = tmp_path / "link.pt"
    link.symlink_to(ckpt_in_folder / "my.pt")
    hard = tmp_path / "hard.pt"
    os.link(ckpt_in_folder / "my.pt", hard)
    before = _tree(ckpt_in_folder)
    for out in (link, hard, ckpt_in_folder / ".." / "d" / "my.pt"):
        code, _, err = run(capsys, "fuse", ckpt_in_folder / "my.pt", "--out", out, "--force")
        one_line_error(code, err, "is the checkpoint")
    assert _tree(ckpt_in_folder) == before


@pytest.mark.parametrize("out_is", ["model", "input", "plot-is-model"])
def test_reckon_never_overwrites_its_model_or_recording(tmp_path, capsys, out_is):
    model, recording = tmp_path / "m.onnx", tmp_path / "walk.csv"
    model.write_bytes(b"model bytes")
    recording.write_text("t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz\n")
    args = [str(model), "--input", str(recording), "--out"]
    if out_is == "model":
        args += [str(model)]
    elif out_is == "input":
        args += [str(recording)]
    else:
        args += [str(tmp_path / "traj.csv"), "--plot", str(model)]
    code = reckon_main(args)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("tinyio-reckon: error:") and len(err.strip().splitlines()) == 1, err
    assert "must not be, contain or lie inside an input" in err
    assert model.read_bytes() == b"model bytes"
    assert recording.read_text() == "t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz\n"


def test_the_rule_itself(tmp_path):
    from tinyio_export.writes import OutputError, refuse_overlaps
    from tinyio_runtime.overlap import overlap_problem

    (tmp_path / "a" / "b").mkdir(parents=True)
    assert overlap_problem({"--out": tmp_path / "c"}, {"the data": tmp_path / "a"}) is None
    assert overlap_problem({"--out": tmp_path / "ab"}, {"the data": tmp_path / "a"}) is None  # a prefix is not inside
    assert "contains" in overlap_problem({"--out": tmp_path}, {"the data": tmp_path / "a" / "b"})
    assert "lies inside" in overlap_problem({"--out": tmp_path / "a" / "b" / "x"}, {"the data": tmp_path / "a"})
    assert overlap_problem({"--out": None, "--plot": ""}, {"the data": tmp_path}) is None
    with pytest.raises(OutputError, match="is the data"):
        refuse_overlaps({"--out": tmp_path / "a" / "." / "b" / ".."}, {"the data": tmp_path / "a"})
