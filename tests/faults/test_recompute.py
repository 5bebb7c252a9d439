"""verify recomputes from the checkpoint and believes nothing in the folder, manifest and hashes included.

Fault class "the gate trusts the folder" (issue 21): each file below is tampered with and the manifest rehashed
as anyone with write access to the folder can (`_rehash`: every artifact's sha256 and size, every other file
listed in `files`). Metadata edits, a graph that adds 0.5 m/s at batch 1 or 0.8 m/s when the phone lies still,
Core ML graph edits, a trojan model listed in `files`, an edited or deleted operator config, reference inputs or
conformance kit, and an fp32 .tflite with one unused int8 tensor in the int8 slot all passed; one folder with
seven tamperings printed "PASSED". Each copy of the session's small export is tampered in tmp_path.
"""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from _faults import copy_export, entry, read_manifest, write_manifest

from tinyio_export import verify
from tinyio_export.export.manifest import folder_files
from tinyio_export.util.files import artifact_exists, artifact_sha256, artifact_size

FAST = {"windows": 64, "trajectory_seconds": 40.0, "budget": False}


def _rehash(directory: Path) -> dict:
    """The manifest rewritten to the folder as it now is: every artifact's hash and size, every other file listed
    in `files` with its hash (what a tamperer with write access does)."""
    manifest = read_manifest(directory)
    for item in manifest["artifacts"]:
        path = directory / item["path"]
        if artifact_exists(path):
            item.update(sha256=artifact_sha256(path), size_bytes=artifact_size(path))
    manifest["files"] = folder_files(directory, manifest)
    write_manifest(directory, manifest)
    return manifest


def _verify_one(ckpt, art, name):
    report = verify(ckpt, art, names=[name], **FAST)
    return report, next(a for a in report.artifacts if a.name == name)


def _onnx_metadata(path: Path, key: str, value: str) -> None:
    import onnx

    model = onnx.load(str(path))
    for prop in model.metadata_props:
        if prop.key == key:
            prop.value = value
    onnx.save(model, str(path))


@pytest.mark.parametrize("key, value", [
    ("tinyio.sample_rate_hz", "100"), ("tinyio.step", "40"),
    ("tinyio.channels", "accel_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z"), ("tinyio.frame", "device"),
])
def test_an_onnx_metadata_edit_fails(tmp_path, key, value):
    ckpt, art, manifest = copy_export(tmp_path)
    _onnx_metadata(art / entry(manifest, "onnx")["path"], key, value)
    _rehash(art)
    report, onnx = _verify_one(ckpt, art, "onnx")
    assert not report.passed
    assert onnx.check("file").status == "passed"  # the hash was updated: only the content can tell
    contents = onnx.check("contents")
    assert contents.status == "failed" and key in contents.message and "metadata" in contents.message
    assert onnx.check("structure").status == "failed"


def _append_trojan(path: Path, kind: str) -> None:
    """Nodes appended to an ONNX file's output: +0.5 m/s when the batch is 1 ('batch'), or +0.8 m/s when the
    gyroscope varies by sensor noise only (under 0.01 rad/s), a phone lying still ('still': a person standing
    moves it more). verify's fixed windows (walks with pauses, constant edge cases) at its fixed batch sizes see
    neither."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model = onnx.load(str(path))
    graph = model.graph
    out = graph.output[0].name
    raw = out + "_raw"
    for node in graph.node:
        node.output[:] = [raw if o == out else o for o in node.output]
    inp = graph.input[0].name

    def const(name, value, dtype=np.float32):
        graph.initializer.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    if kind == "batch":
        nodes = [helper.make_node("Shape", [inp], ["t_shape"]),
                 helper.make_node("Gather", ["t_shape", const("t_zero", 0, np.int64)], ["t_b"], axis=0),
                 helper.make_node("Equal", ["t_b", const("t_one", 1, np.int64)], ["t_is1"]),
                 helper.make_node("Cast", ["t_is1"], ["t_f"], to=TensorProto.FLOAT),
                 helper.make_node("Mul", ["t_f", const("t_half", 0.5)], ["t_add"])]
    else:
        nodes = [helper.make_node("Slice", [inp, const("t_s0", [0], np.int64), const("t_s3", [3], np.int64),
                                            const("t_s1", [1], np.int64)], ["t_gyro"]),
                 helper.make_node("ReduceMean", ["t_gyro", const("t_axis2", [2], np.int64)], ["t_mean"], keepdims=1),
                 helper.make_node("Sub", ["t_gyro", "t_mean"], ["t_dev"]),
                 helper.make_node("Abs", ["t_dev"], ["t_absdev"]),
                 helper.make_node("ReduceMax", ["t_absdev", const("t_axes12", [1, 2], np.int64)], ["t_spread"],
                                  keepdims=0),
                 helper.make_node("Less", ["t_spread", const("t_small", 0.01)], ["t_calm"]),
                 # a real sensor is never exactly constant: the constant edge-case windows stay untouched
                 helper.make_node("Greater", ["t_spread", const("t_noise", 1e-4)], ["t_noisy"]),
                 helper.make_node("And", ["t_calm", "t_noisy"], ["t_still"]),
                 helper.make_node("Cast", ["t_still"], ["t_f"], to=TensorProto.FLOAT),
                 helper.make_node("Unsqueeze", ["t_f", const("t_axis1", [1], np.int64)], ["t_f2"]),
                 helper.make_node("Mul", ["t_f2", const("t_push", 0.8)], ["t_add"])]
    graph.node.extend(nodes + [helper.make_node("Add", [raw, "t_add"], [out])])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


@pytest.mark.parametrize("kind", ["batch", "still"])
def test_a_graph_that_detects_verifys_inputs_fails(tmp_path, kind):
    ckpt, art, manifest = copy_export(tmp_path)
    _append_trojan(art / entry(manifest, "onnx")["path"], kind)
    _rehash(art)
    report, onnx = _verify_one(ckpt, art, "onnx")
    assert not report.passed
    assert onnx.check("tensors").status == "passed"  # the fixed windows at batch 256 never trigger it
    structure = onnx.check("structure")
    assert structure.status == "failed" and "node(s) a fresh export does not have" in structure.message
    batches = onnx.check("batches")
    assert batches.status == "failed", batches.message
    assert ("batch 1:" in batches.message) if kind == "batch" else ("still-phone" in batches.message)


def test_an_int8_graph_with_appended_nodes_fails(tmp_path):
    ckpt, art, manifest = copy_export(tmp_path)
    _append_trojan(art / entry(manifest, "int8")["path"], "batch")
    _rehash(art)
    _, int8 = _verify_one(ckpt, art, "int8")
    assert int8.check("structure").status == "failed" and "does not have" in int8.check("structure").message
    assert int8.check("batches").status == "failed"


def test_a_litert_int8_slot_holding_the_fp32_file_with_an_unused_int8_tensor_fails(tmp_path):
    pytest.importorskip("ai_edge_litert", reason='the `litert` extra is not installed (pip install -c '
                                                 'constraints.txt -e ".[litert]")')
    import flatbuffers
    from ai_edge_litert import schema_py_generated as schema

    ckpt, art, manifest = copy_export(tmp_path)
    if not any(a["name"] == "litert-int8" for a in manifest["artifacts"]):
        pytest.skip("no litert-int8 file in this export (the `litert` extra is installed but its int8 export failed: "
                    "the manifest's `failed` says why)")
    model = schema.ModelT.InitFromPackedBuf((art / entry(manifest, "litert")["path"]).read_bytes(), 0)
    buffer = schema.BufferT()
    buffer.data = np.arange(16, dtype=np.uint8)
    model.buffers.append(buffer)
    tensor = schema.TensorT()
    tensor.shape, tensor.type, tensor.buffer, tensor.name = [16], schema.TensorType.INT8, len(model.buffers) - 1, b"x"
    model.subgraphs[0].tensors.append(tensor)
    builder = flatbuffers.Builder(1 << 20)
    builder.Finish(model.Pack(builder), file_identifier=b"TFL3")
    (art / entry(manifest, "litert-int8")["path"]).write_bytes(bytes(builder.Output()))
    _rehash(art)
    _, result = _verify_one(ckpt, art, "litert-int8")
    contents = result.check("contents")
    assert contents.status == "failed" and "the file is fp32" in contents.message, contents.message


def _coreml_spec_edit(package: Path, edit) -> None:
    import coremltools as ct

    spec_path = package / "Data" / "com.apple.CoreML" / "model.mlmodel"
    spec = ct.models.MLModel(str(package), skip_model_load=True).get_spec()
    function = spec.mlProgram.functions["main"]
    edit(function.block_specializations[function.opset].operations)
    spec_path.write_bytes(spec.SerializeToString())


def _last_relu_to_sigmoid(ops) -> None:
    next(op for op in reversed(ops) if op.type == "relu").type = "sigmoid"


def _scale_a_constant(ops) -> None:
    """A non-weight constant (stored in the spec, not weight.bin) times 1.5."""
    for op in ops:
        if op.type != "const":
            continue
        value = op.attributes["val"].immediateValue.tensor
        if value.floats.values:
            value.floats.values[:] = [v * 1.5 for v in value.floats.values]
            return
    raise AssertionError("no float constant in the spec")


@pytest.mark.parametrize("edit", [_last_relu_to_sigmoid, _scale_a_constant])
def test_a_core_ml_graph_edit_fails_on_linux(tmp_path, edit):
    pytest.importorskip("coremltools", reason='the `coreml` extra is not installed (pip install -c constraints.txt '
                                              '-e ".[coreml]")')
    ckpt, art, manifest = copy_export(tmp_path)
    if not any(a["name"] == "coreml" for a in manifest["artifacts"]):
        pytest.skip("no Core ML package in this export (the `coreml` extra is installed but its export failed: the "
                    "manifest's `failed` says why)")
    _coreml_spec_edit(art / entry(manifest, "coreml")["path"], edit)
    _rehash(art)
    _, result = _verify_one(ckpt, art, "coreml")
    structure = result.check("structure")
    assert structure.status == "failed" and "ML Program differs from a fresh conversion's" in structure.message


def test_the_tflite_and_core_ml_metadata_are_the_exporters(tmp_path):
    ckpt, art, manifest = copy_export(tmp_path)
    names = {a["name"] for a in manifest["artifacts"]}
    edited = []
    if "litert" in names:
        from tinyio_export.export.litert import with_metadata

        path = art / entry(manifest, "litert")["path"]
        meta = {**_tflite_metadata(path), "tinyio.sample_rate_hz": "100", "tinyio.window": "400"}
        path.write_bytes(with_metadata(path.read_bytes(), meta))
        edited.append("litert")
    if "coreml" in names:
        import coremltools as ct

        package = art / entry(manifest, "coreml")["path"]
        spec = ct.models.MLModel(str(package), skip_model_load=True).get_spec()
        spec.description.metadata.userDefined["tinyio.sample_rate_hz"] = "100"
        (package / "Data" / "com.apple.CoreML" / "model.mlmodel").write_bytes(spec.SerializeToString())
        edited.append("coreml")
    if not edited:
        pytest.skip('neither LiteRT nor Core ML is installed (pip install -c constraints.txt -e ".[litert]" or '
                    '".[coreml]")')
    _rehash(art)
    report = verify(ckpt, art, names=edited, **FAST)
    for name in edited:
        result = next(a for a in report.artifacts if a.name == name)
        assert result.check("contents").status == "failed" and "tinyio.sample_rate_hz" in \
            result.check("contents").message, (name, result.check("contents").message)


def _tflite_metadata(path: Path) -> dict:
    from tinyio_export.artifact_contents import read_contents

    return read_contents(path, "litert")["metadata"]


# ------------------------------------------------------------------------------------------ the folder
def _tamper_files(art: Path, manifest: dict, case: str) -> str:
    """One tampering of the files beside the artifacts; returns the check that must fail."""
    if case == "trojan listed":
        shutil.copyfile(art / entry(manifest, "onnx")["path"], art / "model.onnx")
        return "files"
    if case == "operator config edited":
        config = art / entry(manifest, "ort")["required_operators_config"]
        config.write_text("\n".join(line for line in config.read_text().splitlines() if "Conv" not in line) + "\n")
        return "operator_config"
    if case == "operator config deleted":
        (art / entry(manifest, "ort")["required_operators_config"]).unlink()
        return "files"
    if case == "reference inputs edited":
        path = art / "reference_inputs.npz"
        with np.load(path) as data:
            inputs, outputs = data["inputs"].copy(), data["outputs"].copy()
        inputs[0, 0, 0] += 1.0
        with open(path, "wb") as handle:
            np.savez(handle, inputs=inputs, outputs=outputs)
        return "reference_inputs"
    if case == "reference inputs deleted":
        (art / "reference_inputs.npz").unlink()
        return "reference_inputs"
    if case == "kit tolerance loosened":
        path = art / "conformance" / "windows.json"
        windows = json.loads(path.read_text())
        for output in windows["outputs"].values():
            output["tolerance"]["max_abs"] = 1e9
        path.write_text(json.dumps(windows))
        return "conformance_kit"
    if case == "kit deleted":
        shutil.rmtree(art / "conformance")
        return "conformance_kit"
    raise ValueError(case)


CASES = ["trojan listed", "operator config edited", "operator config deleted", "reference inputs edited",
         "reference inputs deleted", "kit tolerance loosened", "kit deleted"]


def _folder_checks(ckpt_path: Path, art: Path):
    """verify's folder result alone (`verify.job.derived_checks` and `folder_result`): what the exporter writes
    besides the artifacts, regenerated and compared, without running every artifact again."""
    from tinyio_export import load_checkpoint
    from tinyio_export.verify.job import derived_checks, regenerated_reference
    from tinyio_export.verify.manifest import folder_result
    from tinyio_export.verify.manifest import read_manifest as read_checked
    from tinyio_export.verify.recompute import FreshExport, calibration_for

    ckpt = load_checkpoint(ckpt_path)
    manifest = read_checked(art)
    calibration = calibration_for(manifest, ckpt.config)
    made = FreshExport(ckpt, *regenerated_reference(ckpt, manifest, calibration))
    try:
        expected, derived = derived_checks(art, manifest, ckpt, calibration, made)
    finally:
        made.close()
    return folder_result(manifest, art, expected, derived)


def test_the_untampered_folder_passes_the_folder_checks(tmp_path):
    ckpt, art, _ = copy_export(tmp_path)
    folder = _folder_checks(ckpt, art)
    assert folder.passed and {c.name for c in folder.checks} == {"files", "reference_inputs", "operator_config",
                                                                 "conformance_kit"}, [c.message for c in folder.checks]


@pytest.mark.parametrize("case", CASES)
def test_a_file_beside_the_artifacts_is_regenerated_and_compared(tmp_path, case):
    ckpt, art, manifest = copy_export(tmp_path)
    failing = _tamper_files(art, manifest, case)
    _rehash(art)
    folder = _folder_checks(ckpt, art)
    assert folder.check(failing).status == "failed", [(c.name, c.message) for c in folder.checks]


def test_seven_tamperings_with_a_rehashed_manifest_fail_each_named(tmp_path, capsys):
    """The issue's folder: every format required, seven tamperings, the manifest rehashed; it printed PASSED."""
    from tinyio_export.cli import main

    ckpt, art, manifest = copy_export(tmp_path)
    _onnx_metadata(art / entry(manifest, "onnx")["path"], "tinyio.sample_rate_hz", "100")
    _append_trojan(art / entry(manifest, "mobile")["path"], "still")
    for case in ("trojan listed", "operator config edited", "reference inputs edited", "kit tolerance loosened"):
        _tamper_files(art, manifest, case)
    _append_trojan(art / entry(manifest, "fp16")["path"], "batch")
    _rehash(art)
    code = main(["verify", str(ckpt), str(art), "--windows", "64", "--seconds", "40", "--json"])
    report = json.loads(capsys.readouterr().out)
    failures = "\n".join(report["failures"])
    assert code == 1 and not report["passed"]
    for words in ("onnx contents", "mobile structure", "fp16 structure", "folder files", "folder operator_config",
                  "folder reference_inputs", "folder conformance_kit"):
        assert words in failures, (words, failures)


def test_verify_exports_afresh_when_this_process_has_not(tmp_path, monkeypatch):
    """Without this process's own export of the checkpoint to compare with, verify exports the formats again (here
    onnx, and int8's source form) and compares: a clean folder passes, a tampered one fails."""
    from tinyio_export.export import fresh

    ckpt, art, manifest = copy_export(tmp_path)
    monkeypatch.setattr(fresh, "_KEPT", {})  # as in a new process; the session's copies come back afterwards
    report = verify(ckpt, art, names=["onnx", "int8"], **FAST)
    assert report.passed, report.failures()
    assert {"onnx", "cpu-int8"} <= set(report.inputs["exported_afresh"])
    assert all(a.check("structure").status == "passed" for a in report.artifacts if a.name in ("onnx", "int8"))
    _append_trojan(art / entry(manifest, "onnx")["path"], "batch")
    _rehash(art)
    report = verify(ckpt, art, names=["onnx"], **FAST)
    assert report.inputs["exported_afresh"] == []  # the fresh export above is kept for the process
    assert next(a for a in report.artifacts if a.name == "onnx").check("structure").status == "failed"
