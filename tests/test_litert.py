"""LiteRT (.tflite): the fp32 and int8 rows of the format table, their runner, contents and verify; and the skip
when the `litert` extra is not installed.

One export of a small random-weight TinyIO with only the LiteRT formats (and the ONNX file beside them). With
random weights the ATE criterion is meaningless: a fake `ate_fn` (test_export's) stands in for it.
"""
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, save_checkpoint, verify
from tinyio_export.artifact_contents import read_contents
from tinyio_export.export import exit_code, export_artifacts, load_runner
from tinyio_export.export.formats import DEFAULT_REQUIRED, FORMATS, slot
from tinyio_export.export.litert import INSTALL_HINT
from tinyio_export.util.errors import ToolMissing

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(2, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)
FAST = {"windows": 64, "trajectory_seconds": 40.0}
LITERT = ("litert", "litert-int8")


def _installed() -> bool:
    try:
        FORMATS["litert"].tool()
        return True
    except ToolMissing:
        return False


needs_litert = pytest.mark.skipif(not _installed(), reason='the `litert` extra is not installed '
                                                           '(pip install -c constraints.txt -e ".[litert]")')


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("litert")
    return save_checkpoint(root / "small.pt", randomize_batchnorm(TinyIO(SMALL), seed=3).eval())


@pytest.fixture(scope="module")
def heldout():
    from tinyio_export.data.bundled import bundled_sequences_dir
    from tinyio_runtime.ronin import load_sequences

    return load_sequences(bundled_sequences_dir("heldout"))


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("litert-out") / "artifacts"
    manifest = export_artifacts(checkpoint, out, formats=["onnx", *LITERT], ate_fn=lambda path: 1.0,
                                progress=False, latency_runs=30)
    return out, manifest


def _entry(manifest: dict, name: str) -> dict:
    return next(a for a in manifest["artifacts"] if a["name"] == name)


def test_the_rows_are_optional_fixed_batch_tflite():
    assert slot("litert", "tinyio") == {"path": "tinyio.tflite", "format": "tflite", "runtime": "litert",
                                        "precision": "fp32", "batch": 1}
    assert slot("litert-int8", "r-resnet")["path"] == "rresnet.int8.tflite"
    assert FORMATS["litert-int8"].needs == ("litert",) and not set(LITERT) & set(DEFAULT_REQUIRED)


def test_without_the_extra_the_formats_are_skipped_and_the_rest_passes(checkpoint, tmp_path, monkeypatch, heldout):
    def missing() -> str:
        raise ToolMissing(f"litert-torch / ai-edge-litert are not installed; install them with `{INSTALL_HINT}`")

    for name in LITERT:
        monkeypatch.setitem(FORMATS, name, dataclasses.replace(FORMATS[name], tool=missing))
    manifest = export_artifacts(checkpoint, tmp_path / "out", formats=["onnx", *LITERT], progress=False)
    assert [a["name"] for a in manifest["artifacts"]] == ["onnx"] and manifest["failed"] == []
    assert [s["name"] for s in manifest["skipped"]] == list(LITERT)
    assert all(INSTALL_HINT in s["reason"] and s["requested_explicitly"] for s in manifest["skipped"])
    assert exit_code(manifest) == 2  # asked for by name: a missing tool is exit 2
    report = verify(checkpoint, tmp_path / "out", data=heldout, budget=False, require="onnx", **FAST)
    assert report.passed, report.failures()
    assert {r.name: r.checks[0].status for r in report.artifacts if r.name in LITERT} == {
        "litert": "skipped", "litert-int8": "skipped"}


@needs_litert
def test_both_files_are_written_checked_and_listed(exported):
    out, manifest = exported
    assert [a["name"] for a in manifest["artifacts"]] == ["onnx", *LITERT], manifest["failed"]
    assert exit_code(manifest) == 0
    for name in LITERT:
        entry = _entry(manifest, name)
        assert {k: entry[k] for k in ("path", "format", "runtime", "precision", "batch")} == slot(name, "tinyio")
        assert entry["export_check"]["passed"] and "litert-torch 0.10.0" in entry["runtime_version"]
    assert _entry(manifest, "litert")["export_check"]["max_abs_diff"] <= 1e-4
    q = _entry(manifest, "litert-int8")["quantization"]
    assert set(q["candidates"]) == {"static", "dynamic"} and q["chosen"] in q["candidates"]
    # both candidates were built and timed: a graph form the static converter rejects would lose a candidate
    assert all("latency" in c for c in q["candidates"].values()), q["candidates"]["static"].get("why_not")
    chosen = q["candidates"][q["chosen"]]
    assert chosen["meets"] and chosen["latency"]["median_ms"] > 0 and chosen["error_vs_fp32"]["max_abs"] >= 0
    faster = [n for n, c in q["candidates"].items() if c["meets"]]
    assert chosen["latency"]["median_ms"] == min(q["candidates"][n]["latency"]["median_ms"] for n in faster)


@needs_litert
def test_contents_are_read_from_the_flatbuffer(exported):
    out, manifest = exported
    fp32 = read_contents(out / "tinyio.tflite", "litert")
    assert fp32["read"] and fp32["precision"] == "fp32" and fp32["input_type"] == "FLOAT32"
    assert (fp32["batch"], fp32["channels"], fp32["window"]) == (1, 6, 200)
    int8 = read_contents(out / "tinyio.int8.tflite", "litert")
    assert int8["precision"] == "int8" and "INT8" in int8["weight_types"] and int8["window"] == 200


@needs_litert
def test_the_runner_matches_the_reference(exported, checkpoint):
    from tinyio_export import load_checkpoint

    out, manifest = exported
    x = np.random.default_rng(0).normal(size=(5, 6, 200)).astype(np.float32)  # 5: not a multiple of any batch
    want = load_checkpoint(checkpoint).model(torch.from_numpy(x)).detach().numpy()
    y = load_runner(_entry(manifest, "litert"), out)(x)
    assert y.shape == (5, 2) and np.abs(y - want).max() <= 1e-4


@needs_litert
def test_verify_passes_then_fails_on_a_tampered_tflite(exported, checkpoint, heldout, tmp_path):
    out, manifest = exported
    report = verify(checkpoint, out, data=heldout, budget=False, require=["onnx", *LITERT], **FAST)
    assert report.passed, report.failures()
    for name in LITERT:
        result = next(r for r in report.artifacts if r.name == name)
        assert [c.status for c in result.checks] == ["passed"] * 6, [(c.name, c.message) for c in result.checks]

    art = tmp_path / "artifacts"
    shutil.copytree(out, art)
    path = art / "tinyio.tflite"
    data = bytearray(path.read_bytes())
    for i in range(len(data) // 2, len(data) // 2 + 64):  # flip bytes in the weights
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    report = verify(checkpoint, art, data=heldout, budget=False, names=["litert"], **FAST)
    result = report.artifacts[0]
    assert not report.passed and result.check("file").status == "failed"
    assert "file changed after export: sha256" in result.check("file").message


@needs_litert
def test_an_int8_tflite_in_the_fp32_slot_fails_the_contents_check(exported, checkpoint, heldout, tmp_path):
    from tinyio_export.util.files import file_sha256

    out, manifest = exported
    art = tmp_path / "artifacts"
    shutil.copytree(out, art)
    shutil.copyfile(art / "tinyio.int8.tflite", art / "tinyio.tflite")
    manifest = json.loads((art / "manifest.json").read_text())  # hashed anew: only the contents check is left
    entry = _entry(manifest, "litert")
    entry["sha256"], entry["size_bytes"] = file_sha256(art / "tinyio.tflite"), (art / "tinyio.tflite").stat().st_size
    (art / "manifest.json").write_text(json.dumps(manifest, indent=2))
    report = verify(checkpoint, art, data=heldout, budget=False, names=["litert"], **FAST)
    contents = report.artifacts[0].check("contents")
    assert contents.status == "failed" and "the file is int8, the manifest says fp32" in contents.message


def test_a_non_tflite_file_is_not_read_as_one(tmp_path):
    path = Path(tmp_path) / "x.tflite"
    path.write_bytes(b"\0" * 64)
    if not _installed():
        assert read_contents(path, "litert")["read"] is False
        return
    with pytest.raises(ValueError, match="not a TFLite flatbuffer"):
        read_contents(path, "litert")


@needs_litert
def test_the_runtime_streams_a_tflite_to_the_runners_trajectory(exported, tmp_path):
    """DeadReckoner on the .tflite (its LiteRT backend, window by window) integrates to the same positions as the
    runner's batched outputs on the same windows; window, step and rate come from the file's metadata."""
    from tinyio_export.data.simulate import simulate_dataset
    from tinyio_runtime import DeadReckoner
    from tinyio_runtime.io import read_recording
    from tinyio_runtime.reckoner import grid_segments, segment_windows

    out, manifest = exported
    (seq,) = simulate_dataset(tmp_path / "data", sequences=1, minutes=0.5, seed=5)
    rec = read_recording(seq)
    reckoner = DeadReckoner(out / "tinyio.tflite", rotor=rec.rotor)
    assert (reckoner.window, reckoner.step, reckoner.rate) == (200, 10, 200.0)
    streamed = np.concatenate([reckoner.push_many(rec.t[i:i + 200], rec.gyro[i:i + 200], rec.accel[i:i + 200],
                                                  rec.game_rv[i:i + 200]) for i in range(0, len(rec), 200)])
    x, stamps = segment_windows(grid_segments(rec.t, rec.gyro, rec.accel, rec.game_rv, reckoner.rate,
                                              rotor=rec.rotor), reckoner.window, reckoner.step)
    v = load_runner(_entry(manifest, "litert"), out)(x)
    positions = np.cumsum(v.astype(np.float64) * reckoner.step_seconds, axis=0)
    assert len(streamed) == len(v) > 50 and reckoner.stats.inferences == len(v)
    np.testing.assert_allclose(streamed[:, 0], stamps)
    assert np.abs(streamed[:, 1:] - positions).max() <= 1e-6
    assert np.abs(positions[-1]).max() > 0.01  # it went somewhere: the comparison is not of zeros


def _weight_types(data: bytes) -> list[str]:
    """The filter tensor type of each weight-bearing op, in graph order (what dynamic-range int8 quantizes)."""
    from ai_edge_litert import schema_py_generated as schema

    from tinyio_export.quantize.tflite import WEIGHT_OPS

    model = schema.ModelT.InitFromPackedBuf(data, 0)
    graph = model.subgraphs[0]
    ops = {v: k for k, v in vars(schema.BuiltinOperator).items() if not k.startswith("_")}
    types = {v: k for k, v in vars(schema.TensorType).items() if not k.startswith("_")}
    out = []
    for op in graph.operators:
        code = model.operatorCodes[op.opcodeIndex]
        if ops.get(max(code.builtinCode, code.deprecatedBuiltinCode)) in WEIGHT_OPS:
            out.append(types[graph.tensors[op.inputs[1]].type])
    return out


@needs_litert
def test_the_tflite_layer_groups_are_the_models_blocks(exported, checkpoint):
    """The groups are named after the torch modules whose weights the ops hold, in order: the same names the fp16
    search uses (`fp16.layer_of`)."""
    from tinyio_export import load_checkpoint
    from tinyio_export.quantize.fp16 import layer_of
    from tinyio_export.quantize.tflite import tflite_layer_groups

    out, _ = exported
    groups = tflite_layer_groups((out / "tinyio.tflite").read_bytes())
    want = []
    for name, p in load_checkpoint(checkpoint).deploy_model().named_parameters():
        layer = layer_of(name)
        if name.endswith("weight") and p.dim() >= 2 and (not want or want[-1] != layer):
            want.append(layer)
    assert [layer for layer, _ in groups] == want and want[0] == "stem" and len(want) > 5


@needs_litert
def test_dynamic_range_keeps_the_named_layers_float(exported):
    from tinyio_export.quantize.tflite import quantize_dynamic, tflite_layer_groups

    out, _ = exported
    data = (out / "tinyio.tflite").read_bytes()
    groups = tflite_layer_groups(data)
    every = _weight_types(quantize_dynamic(data))
    assert set(every) == {"INT8"}
    first_two = sum(len(names) for _, names in groups[:2])
    kept = _weight_types(quantize_dynamic(data, [n for _, names in groups[:2] for n in names]))
    assert kept[:first_two] == ["FLOAT32"] * first_two and set(kept[first_two:]) == {"INT8"}


@needs_litert
def test_the_dynamic_search_keeps_layers_float_until_the_criterion_is_met(exported, tmp_path):
    """A judge that passes only files with at least two float layers: the search stops at two, and reports the
    attempts before it; a judge that never passes: the search stops at its limit and returns the closest file."""
    from types import SimpleNamespace

    from tinyio_export.export import litert

    out, manifest = exported
    meta = {"int8": {"tinyio.precision": "int8"}}
    ctx = SimpleNamespace(work=tmp_path, meta=meta, say=lambda message: None)

    def judge(path, need=2):
        floats = _weight_types(path.read_bytes()).count("FLOAT32")
        ate = 1.0 if floats >= need else 9.0 / (1 + floats)  # closer as more stay float
        return {"ate_change_pct": ate, "ate_change_pct_by_basis": {"held-out": ate}, "meets": floats >= need,
                "why_not": None if floats >= need else "too few float layers"}

    path, figures = litert._dynamic_search(ctx, out / "tinyio.tflite", judge)
    assert figures["meets"] and figures["float_layers"] == ["stem", "stages.0.0"]
    assert [a["meets"] for a in figures["attempts"]] == [False, False, True]
    assert read_contents(path, "litert")["metadata"]["tinyio.precision"] == "int8"

    path, figures = litert._dynamic_search(ctx, out / "tinyio.tflite", lambda p: judge(p, need=10 ** 6))
    assert not figures["meets"] and len(figures["attempts"]) == litert.LITERT_MAX_FLOAT_LAYERS + 1
    assert len(figures["float_layers"]) == litert.LITERT_MAX_FLOAT_LAYERS  # the closest: the most kept float
