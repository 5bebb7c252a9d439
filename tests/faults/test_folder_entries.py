"""The folder holds what the exporter writes, and only in the form it writes it (issue 21, audit of round 3).

Found passing (the manifest rehashed): a file of the kit replaced by a symlink to a copy outside the folder (same
content: it passed, and its target can change after verify; an app bundling the folder takes whatever it points
to), a symlink to a folder outside (`notes -> /etc`: a warning only); and an artifact of many GB was read whole
(onnx.load of a sparse 8 GB `tinyio.onnx`). Now every symlink and every entry that is not a regular file or a
folder fails `files`, and an artifact larger than the checkpoint's model can be (`artifact_size_limit`, derived
from the checkpoint) fails unread.
"""
import os
import shutil

from _faults import copy_export, entry, write_manifest
from test_recompute import _folder_checks, _rehash

from tinyio_export import load_checkpoint, verify
from tinyio_export.verify.job import artifact_size_limit

FAST = {"windows": 64, "trajectory_seconds": 40.0, "budget": False}


def test_a_kit_file_made_a_symlink_to_a_same_content_file_fails(tmp_path):
    """(A symlink to a file outside is refused by the manifest's path rule, exit 2: it held before.)"""
    ckpt, art, _ = copy_export(tmp_path)
    shutil.copyfile(art / "conformance" / "README.md", art / "notes.md")  # a stray non-model file: a warning
    (art / "conformance" / "README.md").unlink()
    os.symlink("../notes.md", art / "conformance" / "README.md")
    manifest = _rehash(art)
    manifest["files"] = [f for f in manifest["files"] if f["path"] != "notes.md"]  # left unlisted: a warning
    write_manifest(art, manifest)
    check = _folder_checks(ckpt, art).check("files")
    assert check.status == "failed" and "conformance/README.md -> ../notes.md" in check.message, check.message


def test_a_symlink_to_a_folder_outside_and_a_fifo_fail(tmp_path):
    ckpt, art, _ = copy_export(tmp_path)
    os.symlink("/etc", art / "notes")
    os.mkfifo(art / "pipe")
    check = _folder_checks(ckpt, art).check("files")
    assert check.status == "failed" and "notes -> /etc" in check.message and "pipe (not a regular file)" in \
        check.message, check.message


def test_an_artifact_larger_than_the_model_can_be_fails_unread(tmp_path):
    ckpt, art, manifest = copy_export(tmp_path)
    path = art / entry(manifest, "onnx")["path"]
    limit = artifact_size_limit(load_checkpoint(ckpt))
    with open(path, "r+b") as handle:  # sparse: no disk, and never read
        handle.truncate(limit + 1)
    _rehash(art)
    report = verify(ckpt, art, names=["onnx"], **FAST)
    onnx = next(a for a in report.artifacts if a.name == "onnx")
    assert onnx.check("file").status == "failed" and "more than any file of this checkpoint's model can" in \
        onnx.check("file").message
    assert onnx.check("contents").status == "skipped"


def test_the_size_limit_holds_every_file_of_the_small_export(tmp_path):
    from tinyio_export.util.files import artifact_size

    ckpt, art, manifest = copy_export(tmp_path)
    limit = artifact_size_limit(load_checkpoint(ckpt))
    assert all(artifact_size(art / a["path"]) < limit for a in manifest["artifacts"])


def test_calibration_windows_verify_cannot_regenerate_are_named_not_run(tmp_path):
    """The manifest's calibration_data path is a claim: pointed nowhere, the calibration windows of
    reference_inputs.npz were not regenerated, yet the check said 'regenerated (seeded and calibration windows
    ...): the same'. Now what it compared is said, and the calibration windows are listed as not run."""
    from _faults import read_manifest, write_manifest

    ckpt, art, _ = copy_export(tmp_path)
    manifest = read_manifest(art)
    assert manifest["reference_inputs"].get("calibration_data")
    manifest["reference_inputs"]["calibration_data"] = str(tmp_path / "nowhere")
    write_manifest(art, manifest)
    folder = _folder_checks(ckpt, art)
    assert folder.check("reference_inputs").status == "passed"
    assert "calibration windows" not in folder.check("reference_inputs").message
    assert folder.check("reference_calibration").status == "skipped" and "not run" in \
        folder.check("reference_calibration").message


def test_an_artifact_listed_twice_refuses_the_manifest(tmp_path, capsys):
    from _faults import one_line_error, read_manifest, verify_cli, write_manifest

    ckpt, art, _ = copy_export(tmp_path)
    manifest = read_manifest(art)
    manifest["artifacts"].append(dict(entry(manifest, "onnx")))
    write_manifest(art, manifest)
    code, _, err = verify_cli(capsys, ckpt, art)
    one_line_error(code, err, "artifacts lists onnx more than once")
