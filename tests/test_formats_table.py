"""FORMATS is the one table the export, verify and the CLI read: a new format is one row and one write function
(docs/architecture.md). Shown here with a format the project does not have, added for the test only."""
import shutil

import pytest
from conftest import randomize_batchnorm
from test_export import SMALL

from tinyio_export import TinyIO, save_checkpoint, verify
from tinyio_export.export import FORMATS, export_artifacts
from tinyio_export.export.formats import DEFAULT_REQUIRED, Format, artifact_path, parse_formats
from tinyio_export.forms import CPU
from tinyio_export.pipeline import pick_per_precision


def write_onnx_copy(ctx, opts):
    """A format made from the onnx file (a byte copy), checked like any fp32 file."""
    shutil.copyfile(ctx.built("onnx"), ctx.path("onnx-copy"))
    check, tol = ctx.fixed_check("onnx-copy")
    return {"check": check, "tolerance": tol, "opset": 18, "_detail": "copied"}


@pytest.fixture
def one_more_row(monkeypatch):
    row = Format("onnx-copy", ".copy.onnx", "onnx", "onnxruntime", "fp32", "dynamic", CPU, write_onnx_copy,
                 needs=("onnx",), required=False, purpose="a test's format")
    monkeypatch.setitem(FORMATS, "onnx-copy", row)
    return row


def test_a_new_format_is_one_row_and_one_function(tmp_path, one_more_row):
    ckpt = save_checkpoint(tmp_path / "m.pt", randomize_batchnorm(TinyIO(SMALL), seed=1).eval())
    assert "onnx-copy" in parse_formats("all") and "onnx-copy" not in DEFAULT_REQUIRED  # required=False
    manifest = export_artifacts(ckpt, tmp_path / "out", formats=["onnx-copy"], progress=False)
    assert [a["name"] for a in manifest["artifacts"]] == ["onnx-copy"] and not manifest["failed"]
    entry = manifest["artifacts"][0]
    assert entry["path"] == artifact_path("onnx-copy", "tinyio") == "tinyio.copy.onnx"
    assert (tmp_path / "out" / "tinyio.copy.onnx").is_file()
    assert not (tmp_path / "out" / "tinyio.onnx").exists()  # its base was written for it, then removed
    report = verify(ckpt, tmp_path / "out", require="onnx-copy", windows=32, trajectory_seconds=20.0)
    assert report.passed, report.failures()
    checked = {a.name: [c.name for c in a.checks] for a in report.artifacts}
    assert {"file", "contents", "tensors", "trajectories"} <= set(checked["onnx-copy"])


def test_a_failed_base_is_reported_under_the_format_that_needed_it(tmp_path, one_more_row, monkeypatch):
    def broken_onnx(ctx, opts):
        raise RuntimeError("the exporter broke")

    monkeypatch.setitem(FORMATS, "onnx", Format(**{**FORMATS["onnx"].__dict__, "write": broken_onnx}))
    ckpt = save_checkpoint(tmp_path / "m.pt", randomize_batchnorm(TinyIO(SMALL), seed=1).eval())
    manifest = export_artifacts(ckpt, tmp_path / "out", formats=["onnx-copy"], progress=False)
    assert [f["name"] for f in manifest["failed"]] == ["onnx-copy"]  # the base's own failure is not listed
    assert "needs tinyio.onnx, whose export failed (RuntimeError: the exporter broke)" in manifest["failed"][0]["error"]


def test_pick_per_precision_takes_the_fastest_passing_file():
    rows = [{"name": "onnx", "runtime": "onnxruntime", "precision": "fp32", "latency_ms": 1.4, "verdict": "pass"},
            {"name": "litert", "runtime": "litert", "precision": "fp32", "latency_ms": 0.9, "verdict": "pass"},
            {"name": "fast-but-wrong", "runtime": "x", "precision": "fp32", "latency_ms": 0.1, "verdict": "FAIL"},
            {"name": "int8", "runtime": "onnxruntime", "precision": "int8", "latency_ms": 1.1, "verdict": "pass"},
            {"name": "untimed", "runtime": "coreml", "precision": "fp16", "latency_ms": None, "verdict": "pass"}]
    assert pick_per_precision(rows) == {"fp32": "litert (litert, 0.90 ms)", "int8": "int8 (onnxruntime, 1.10 ms)"}
