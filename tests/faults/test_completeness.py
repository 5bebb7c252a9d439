"""Every format the folder must hold is there, and every file in it is hashed by the manifest or named.

Fault class "the gate has holes", third item (issue 15): an artifact deleted together with its manifest entry went
unnoticed, an emptied manifest printed "PASSED: every check", `tinyio.required_operators.config` was not hashed.
"""
import shutil

import pytest
from _faults import copy_export, entry, one_line_error, read_manifest, verify_cli, write_manifest

from tinyio_export.util.files import remove_artifact


def _failures(out: str) -> list[str]:
    return [line.strip() for line in out.splitlines() if line.strip().startswith("- ")]


def test_an_empty_manifest_fails(tmp_path, capsys):
    ckpt, art, manifest = copy_export(tmp_path)
    for a in manifest["artifacts"]:
        remove_artifact(art / a["path"])  # a file, or a package directory (.mlpackage)
    manifest["artifacts"] = []
    write_manifest(art, manifest)
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1 and "PASSED" not in out
    assert "- manifest export: the manifest lists no artifacts: nothing was verified" in _failures(out)
    code, out, _ = verify_cli(capsys, ckpt, art, "--require", "none")  # even when nothing is required
    assert code == 1 and "the manifest lists no artifacts" in out


@pytest.mark.parametrize("name", ["fp16", "int8", "ort"])
def test_an_artifact_deleted_with_its_entry_fails(tmp_path, capsys, name):
    ckpt, art, manifest = copy_export(tmp_path)
    (art / entry(manifest, name)["path"]).unlink()
    manifest["artifacts"] = [a for a in manifest["artifacts"] if a["name"] != name]
    write_manifest(art, manifest)
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1
    assert any(f.startswith(f"- {name} export: required format {name} is not in the manifest") for f in _failures(out))


def _as_exported(art, manifest) -> None:
    """The folder as `export --formats` of its artifacts writes it: the conformance kit of these ONNX files (verify
    regenerates it) and the manifest's `files`."""
    from tinyio_export.export.conformance import write_conformance_kit
    from tinyio_export.export.manifest import folder_files

    shutil.rmtree(art / "conformance")
    manifest["conformance"] = write_conformance_kit(art, manifest)
    manifest["files"] = folder_files(art, manifest)
    write_manifest(art, manifest)


def test_require_names_the_formats_a_subset_folder_holds(tmp_path, capsys):
    ckpt, art, manifest = copy_export(tmp_path)
    keep = {"onnx", "int8"}
    for a in manifest["artifacts"]:
        if a["name"] not in keep:
            remove_artifact(art / a["path"])
    manifest["artifacts"] = [a for a in manifest["artifacts"] if a["name"] in keep]
    (art / "tinyio.required_operators.config").unlink()
    _as_exported(art, manifest)
    code, out, _ = verify_cli(capsys, ckpt, art, "--require", "onnx,int8")
    assert code == 0, out
    code, out, _ = verify_cli(capsys, ckpt, art)  # the default asks for every format the exporter always writes
    assert code == 1 and "required format fp16 is not in the manifest" in out
    # required but absent: skipped at export (executorch not installed) or exported and then deleted (installed)
    skipped = "executorch" in {s.get("name") for s in manifest.get("skipped", []) if isinstance(s, dict)}
    code, out, _ = verify_cli(capsys, ckpt, art, "--require", "executorch")
    assert code == 1
    assert ("executorch export: required format not exported" if skipped
            else "required format executorch is not in the manifest") in out, out
    code, _, err = verify_cli(capsys, ckpt, art, "--require", "onnx,tflite")
    one_line_error(code, err, "--require: unknown format(s) tflite")


def test_the_operator_config_and_reference_inputs_are_hashed(tmp_path, capsys):
    ckpt, art, manifest = copy_export(tmp_path)
    kit = set(manifest["conformance"]["files"])  # the conformance kit's files are hashed too
    assert {f["path"] for f in manifest["files"]} == {"reference_inputs.npz", "tinyio.required_operators.config"} | kit
    config = art / "tinyio.required_operators.config"
    config.write_text(config.read_text() + "ai.onnx;18;Einsum\n")
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1 and "- folder files: tinyio.required_operators.config changed after export" in out
    assert "- folder operator_config: tinyio.required_operators.config is not what a fresh conversion writes" in out
    config.unlink()
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1 and "tinyio.required_operators.config is missing" in out


def test_an_unexpected_model_file_fails_and_other_files_are_named(tmp_path, capsys):
    ckpt, art, manifest = copy_export(tmp_path)
    (art / "notes.txt").write_text("the release notes\n")
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 0, out
    assert any(line.startswith("WARNING: folder files: unexpected file(s), not verified: notes.txt")
               for line in out.splitlines()), out
    (art / "sub").mkdir()
    shutil.copyfile(art / entry(manifest, "onnx")["path"], art / "sub" / "other.onnx")
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1 and "unexpected model file(s) the manifest does not hash: sub/other.onnx" in out
    assert read_manifest(art) == manifest  # verify never writes into the folder it checks
