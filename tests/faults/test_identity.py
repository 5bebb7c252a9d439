"""What a file is, is read from the file: precision, input shape and graph form against its manifest entry and slot.

Fault class "the gate has holes", second item (issue 15): the fp16 file in the int8 slot and the batch-1
mobile file as `tinyio.onnx` passed, because precision, batch and graph form were taken from the manifest.
"""
import pytest
from _faults import copy_export, entry, put_file, verify_cli, write_manifest

from tinyio_export.artifact_contents import read_contents


def _failures(out: str) -> list[str]:
    return [line.strip() for line in out.splitlines() if line.strip().startswith("- ")]


@pytest.mark.parametrize("source,slot,expected", [
    ("fp16", "int8", "the file is fp16, the manifest says int8"),
    ("onnx", "int8", "the file is fp32, the manifest says int8"),
    ("int8", "fp16", "the file is int8, the manifest says fp16"),
    ("mobile", "onnx", "input batch is 1, the manifest says dynamic"),
    ("onnx", "mobile", "input batch is dynamic, the manifest says 1"),
    ("onnx", "fp16", "the file is fp32, the manifest says fp16"),
])
def test_a_file_in_another_slot_fails_its_contents_check(tmp_path, capsys, source, slot, expected):
    ckpt, art, manifest = copy_export(tmp_path)
    put_file(art, manifest, slot, art / entry(manifest, source)["path"])
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1, out
    lines = [f for f in _failures(out) if f.startswith(f"- {slot} contents:")]
    assert lines and expected in lines[0], out


def test_editing_the_manifest_to_match_the_file_does_not_help(tmp_path, capsys):
    """The fp16 file as int8 with the manifest entry saying fp16: the slot (the project's table) still says int8."""
    ckpt, art, manifest = copy_export(tmp_path)
    put_file(art, manifest, "int8", art / entry(manifest, "fp16")["path"])
    entry(manifest, "int8").update(precision="fp16", tolerance={"max_abs": 1e-2})
    write_manifest(art, manifest)
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1
    line = next(f for f in _failures(out) if f.startswith("- int8 contents:"))
    assert "the file is fp16, the int8 slot says int8" in line and "differs from the slot's precision" in line


def test_a_file_that_is_not_its_format_fails(tmp_path, capsys):
    ckpt, art, manifest = copy_export(tmp_path)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00not an onnx model" * 100)
    put_file(art, manifest, "onnx", junk)
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1 and "Traceback" not in out
    assert any(f.startswith("- onnx contents: cannot read tinyio.onnx as onnx") for f in _failures(out)), out


def test_every_exported_file_reads_as_its_slot(tmp_path):
    _, art, manifest = copy_export(tmp_path)
    facts = {a["name"]: read_contents(art / a["path"], a["runtime"]) for a in manifest["artifacts"]}
    assert {n: f["precision"] for n, f in facts.items() if f["read"]} == {
        n: a["precision"] for n, a in ((a["name"], a) for a in manifest["artifacts"]) if facts[n]["read"]}
    assert facts["mobile"]["batch"] == 1 and facts["onnx"]["batch"] == "dynamic" and facts["int8"]["batch"] == "dynamic"
    assert facts["mobile"]["conv_dims"] == [2] and facts["fp16"]["conv_dims"] == [1]
    assert facts["int8"]["conv_dims"] == [2]
    assert facts["ort"]["window"] == 200 and facts["torchscript"]["storages"] == ["FloatStorage"]
