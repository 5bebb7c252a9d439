"""Core ML: `tinyio.mlpackage` (fp32 compute) and `tinyio.fp16.mlpackage` (fp16 compute), an optional extra.

Off macOS Core ML cannot predict: the export and verify check what can be checked (the package loads, its
contract, its ops, its weights against the deploy model's) and name the prediction as not run, never passed.
One small random-weight export (onnx + both packages) per module; tests that tamper copy it first.
"""
import json
import os
import shutil
import stat
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, save_checkpoint, verify
from tinyio_export.checkpoint import load_checkpoint
from tinyio_export.cli import main
from tinyio_export.export import exit_code, export_artifacts
from tinyio_export.export.formats import DEFAULT_REQUIRED, FORMATS, artifact_path
from tinyio_export.onnx_file import build_metadata
from tinyio_export.util import mlpackage
from tinyio_export.util.files import artifact_sha256, artifact_size, remove_artifact, tree_sha256
from tinyio_export.util.runners import cannot_run_here, load_runner

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(2, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)
FAST = {"windows": 32, "trajectory_seconds": 30.0}
NOT_RUN = "not run here: needs macOS (Core ML predicts only on Apple platforms)"
ON_MAC = sys.platform == "darwin"


def _have_coremltools() -> bool:
    try:
        import coremltools  # noqa: F401
    except ImportError:
        return False
    return True


needs_coremltools = pytest.mark.skipif(not _have_coremltools(), reason='coremltools is not installed (the `coreml` '
                                       'extra: pip install -c constraints.txt -e ".[coreml]")')


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(checkpoint path, artifact dir, manifest) of onnx + both Core ML packages of a small random-weight TinyIO."""
    if not _have_coremltools():
        pytest.skip('coremltools is not installed (pip install -c constraints.txt -e ".[coreml]")')
    root = tmp_path_factory.mktemp("coreml")
    torch.manual_seed(0)
    ckpt = save_checkpoint(root / "small.pt", randomize_batchnorm(TinyIO(SMALL), seed=2).eval())
    out = root / "artifacts"
    manifest = export_artifacts(ckpt, out, formats="onnx,coreml,coreml-fp16", progress=False)
    return ckpt, out, manifest


def _entry(manifest: dict, name: str) -> dict:
    return next(a for a in manifest["artifacts"] if a["name"] == name)


def _copy(exported, tmp_path: Path) -> tuple[Path, dict]:
    _, src, manifest = exported
    dst = tmp_path / "artifacts"
    shutil.copytree(src, dst, symlinks=True)
    return dst, json.loads(json.dumps(manifest))


def _write_manifest(directory: Path, manifest: dict) -> None:
    (directory / "manifest.json").write_text(json.dumps(manifest, indent=2))


def _rehash(directory: Path, manifest: dict, name: str) -> None:
    """The manifest edited to the `name` package's current hash and size, as a tamperer would."""
    package = directory / _entry(manifest, name)["path"]
    _entry(manifest, name).update(sha256=artifact_sha256(package), size_bytes=artifact_size(package))
    _write_manifest(directory, manifest)


def _weight_data_offset(package: Path, const_name: str) -> int:
    """Where in weights/weight.bin the data of the const `const_name` starts (MIL blob storage: the op's offset
    points at a 64-byte record: sentinel u32, dtype u32, size u64, data offset u64)."""
    import coremltools as ct

    spec = ct.models.MLModel(str(package), skip_model_load=True).get_spec()
    function = spec.mlProgram.functions["main"]
    ops = function.block_specializations[function.opset].operations
    const = next(op for op in ops if op.type == "const" and op.outputs[0].name == const_name)
    record = const.attributes["val"].blobFileValue.offset
    blob = (package / "Data" / "com.apple.CoreML" / "weights" / "weight.bin").read_bytes()
    sentinel, _, size, data_offset = struct.unpack_from("<IIQQ", blob, record)
    assert sentinel == 0xDEADBEEF and size > 0
    return data_offset


def _flip_weight_byte(package: Path, const_name: str, byte: int) -> None:
    path = package / "Data" / "com.apple.CoreML" / "weights" / "weight.bin"
    data = bytearray(path.read_bytes())
    data[_weight_data_offset(package, const_name) + byte] ^= 0x40  # an exponent bit of the tensor's first element
    path.write_bytes(bytes(data))


# ------------------------------------------------------------------------------------------ the rows
def test_the_rows_are_optional_and_named_after_the_architecture():
    for name, suffix, precision in (("coreml", ".mlpackage", "fp32"), ("coreml-fp16", ".fp16.mlpackage", "fp16")):
        row = FORMATS[name]
        assert (row.suffix, row.format, row.runtime, row.precision, row.batch) == (
            suffix, "mlpackage", "coreml", precision, 1)
        assert row.required is False and row.tool is not None and name not in DEFAULT_REQUIRED
    assert artifact_path("coreml", "tinyio") == "tinyio.mlpackage"
    assert artifact_path("coreml-fp16", "r-resnet") == "rresnet.fp16.mlpackage"


def test_without_coremltools_the_formats_are_skipped_and_named(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "coremltools", None)  # `import coremltools` raises ImportError
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "small.pt", TinyIO(SMALL).eval())
    manifest = export_artifacts(ckpt, tmp_path / "out", formats="onnx,coreml,coreml-fp16", progress=False)
    assert [a["name"] for a in manifest["artifacts"]] == ["onnx"]
    assert [s["name"] for s in manifest["skipped"]] == ["coreml", "coreml-fp16"]
    for item in manifest["skipped"]:
        assert "coremltools is not installed" in item["reason"]
        assert 'pip install -c constraints.txt -e ".[coreml]"' in item["reason"]
    assert exit_code(manifest) == 2  # asked for by name
    assert not list((tmp_path / "out").glob("*.mlpackage"))
    report = verify(ckpt, tmp_path / "out", require="onnx", budget=False, **FAST)
    assert report.passed
    skipped = {a.name: a for a in report.artifacts if a.name.startswith("coreml")}
    assert {n: a.status for n, a in skipped.items()} == {"coreml": "skipped", "coreml-fp16": "skipped"}
    assert any(line.startswith("coreml export: not exported: coremltools is not installed")
               for line in report.not_run())
    report = verify(ckpt, tmp_path / "out", require="onnx,coreml", budget=False, **FAST)
    assert not report.passed  # a required format that was skipped fails
    assert "coreml export: required format not exported" in "\n".join(report.failures())


# ------------------------------------------------------------------------------------------ export
@needs_coremltools
def test_export_writes_both_packages_and_checks_what_linux_can(exported):
    ckpt, out, manifest = exported
    assert manifest["failed"] == [] and manifest["skipped"] == [] and exit_code(manifest) == 0
    assert [a["name"] for a in manifest["artifacts"]] == ["onnx", "coreml", "coreml-fp16"]
    loaded = load_checkpoint(ckpt)
    for name, precision in (("coreml", "fp32"), ("coreml-fp16", "fp16")):
        entry = _entry(manifest, name)
        package = out / entry["path"]
        assert package.is_dir() and (package / "Manifest.json").is_file()
        assert entry["sha256"] == artifact_sha256(package) == tree_sha256(package)
        assert entry["size_bytes"] == artifact_size(package) > 0
        umask = os.umask(0)
        os.umask(umask)  # the usual permissions, not the converter's temporary folders' 0700 / 0600
        assert {stat.S_IMODE(p.stat().st_mode) for p in package.rglob("*") if p.is_file()} == {0o666 & ~umask}
        assert {stat.S_IMODE(p.stat().st_mode) for p in [package, *package.rglob("*")] if p.is_dir()} == {
            0o777 & ~umask}
        check = entry["export_check"]
        static = check["static"]
        assert static["problems"] == [] and static["model_type"] == "mlProgram"
        assert static["contract"]["inputs"] == [{"name": "imu", "kind": "multiArrayType", "shape": [1, 6, 200],
                                                 "type": "FLOAT32"}]
        assert static["contract"]["outputs"] == [{"name": "velocity", "kind": "multiArrayType", "shape": [1, 2],
                                                  "type": "FLOAT32"}]
        assert {"conv", "linear", "avg_pool", "max_pool", "sigmoid"} <= set(static["ops"])
        weights = static["weights"]
        deploy_tensors = sum(1 for k in loaded.deploy_model().state_dict() if k.endswith((".weight", ".bias")))
        assert weights["compared"] == weights["reference_tensors"] == deploy_tensors
        assert weights["passed"] and weights["bit_exact"] and weights["precision"] == precision
        if precision == "fp32":
            assert weights["max_abs_diff"] == 0.0
        else:  # float16 rounding: at most 2^-11 of |w| in the normal range
            assert 0.0 < weights["max_abs_diff"] and weights["max_rel_diff"] <= 2.0 ** -11
        assert entry["coreml_export"]["compute_precision"] == precision
        assert entry["coreml_export"]["convert_to"] == "mlprogram"
        if ON_MAC:  # pragma: no cover
            assert check["prediction"]["status"] == "passed" and check["max_abs_diff"] <= entry["tolerance"]["max_abs"]
        else:
            assert check["prediction"] == {"status": "skipped", "reason": NOT_RUN}
            assert "max_abs_diff" not in check  # no figure that looks like a parity result
        facts = mlpackage.read_package(package)
        want_meta = build_metadata(loaded.deploy_model().config, loaded.sha256, precision)
        assert {k: v for k, v in facts["metadata"]["user_defined"].items() if k.startswith("tinyio.")} == want_meta
        assert facts["metadata"]["author"] == "tinyio-export" and facts["metadata"]["version"]
        assert "velocity" in facts["metadata"]["description"]
    fp16 = mlpackage.read_package(out / "tinyio.fp16.mlpackage")
    assert {str(w.dtype) for w in fp16["weights"].values()} == {"float16"}
    assert fp16["ops"]["cast"] == 2  # float32 in, float16 compute, float32 out


@needs_coremltools
def test_the_package_weights_are_compared_with_the_model(exported, tmp_path):
    ckpt, out, _ = exported
    deploy = load_checkpoint(ckpt).deploy_model()
    facts = mlpackage.read_package(out / "tinyio.mlpackage")
    reference = mlpackage.reference_weights(deploy)
    assert mlpackage.compare_weights(facts["weights"], reference, "fp32")["passed"]
    # another checkpoint of the same layout: every tensor differs
    torch.manual_seed(7)
    other = save_checkpoint(tmp_path / "other.pt", randomize_batchnorm(TinyIO(SMALL), seed=7).eval())
    result = mlpackage.compare_weights(facts["weights"], mlpackage.reference_weights(
        load_checkpoint(other).deploy_model()), "fp32")
    assert not result["passed"] and len(result["differ"]) == result["compared"]
    # one element changed by 1e-3: found, named
    changed = {k: v.copy() for k, v in reference.items()}
    changed["net_stem_fused_weight"].flat[0] += 1e-3
    result = mlpackage.compare_weights(facts["weights"], changed, "fp32")
    assert [d["name"] for d in result["differ"]] == ["net_stem_fused_weight"]
    assert "1 weight tensor(s) differ from the model's (net_stem_fused_weight: element 0" in \
        mlpackage.weight_problems(result)[0]
    # a tensor the package lacks, one the model lacks
    result = mlpackage.compare_weights({k: v for k, v in facts["weights"].items() if "stem" not in k}, reference,
                                       "fp32")
    assert sorted(result["missing"]) == ["net_stem_fused_bias", "net_stem_fused_weight"]
    result = mlpackage.compare_weights({**facts["weights"], "net_extra_weight": np.ones(3, np.float32)}, reference,
                                       "fp32")
    assert result["unknown"] == ["net_extra_weight"] and not result["passed"]
    # the fp16 package against the fp32 rule: stored as float16, so it is not the fp32 package
    half = mlpackage.read_package(out / "tinyio.fp16.mlpackage")
    assert mlpackage.compare_weights(half["weights"], reference, "fp16")["passed"]
    assert "stored as float16" in mlpackage.compare_weights(half["weights"], reference, "fp32")["differ"][0]["problem"]


@needs_coremltools
def test_the_contract_is_checked():
    good = {"model_type": "mlProgram",
            "inputs": [{"name": "imu", "kind": "multiArrayType", "shape": [1, 6, 200], "type": "FLOAT32"}],
            "outputs": [{"name": "velocity", "kind": "multiArrayType", "shape": [1, 2], "type": "FLOAT32"}]}
    kw = {"input_name": "imu", "output_name": "velocity", "channels": 6, "window": 200, "out_dim": 2}
    assert mlpackage.contract_problems(good, **kw) == []
    renamed = {**good, "inputs": [{**good["inputs"][0], "name": "input_1"}]}
    assert mlpackage.contract_problems(renamed, **kw) == [
        "input is input_1 FLOAT32 [1, 6, 200], expected imu FLOAT32 [1, 6, 200]"]
    half_out = {**good, "outputs": [{**good["outputs"][0], "type": "FLOAT16"}], "model_type": "neuralNetwork"}
    assert mlpackage.contract_problems(half_out, **kw) == [
        "the model is a neuralNetwork, not an ML Program",
        "output is velocity FLOAT16 [1, 2], expected velocity FLOAT32 [1, 2]"]


# ------------------------------------------------------------------------------------------ verify
@needs_coremltools
def test_verify_checks_the_packages_and_names_parity_as_not_run(exported, capsys):
    ckpt, out, manifest = exported
    report = verify(ckpt, out, require="onnx,coreml,coreml-fp16", budget=False, **FAST)
    assert report.passed, report.failures()
    for name in ("coreml", "coreml-fp16"):
        art = next(a for a in report.artifacts if a.name == name)
        assert [c.name for c in art.checks] == ["file", "contents", "structure", "tensors", "batches", "trajectories"]
        assert art.check("file").status == "passed"
        assert art.check("structure").status == "passed", art.check("structure").message  # MIL vs a fresh conversion
        contents = art.check("contents")
        assert contents.status == "passed", contents.message
        assert "weight tensors as the checkpoint's deploy model's" in contents.message
        assert contents.details["weights"]["passed"] and contents.details["conv_dims"] == [2]
        if ON_MAC:  # pragma: no cover
            assert art.check("tensors").status == art.check("trajectories").status == "passed"
            continue
        for check in ("tensors", "batches", "trajectories"):
            assert art.check(check).status == "skipped" and art.check(check).message == NOT_RUN
            assert f"{name} {check}: {NOT_RUN}" in report.not_run()
        assert art.not_run == ["tensors", "batches", "trajectories"]
    if ON_MAC:  # pragma: no cover
        return
    code = main(["verify", str(ckpt), str(out), "--require", "onnx", "--windows", "32", "--seconds", "30"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "NOT RUN (6 checks, not counted as passed):" in text
    assert f"  - coreml trajectories: {NOT_RUN}" in text and f"  - coreml-fp16 tensors: {NOT_RUN}" in text
    assert "PASSED: every check that ran; 6 not run (listed above)" in text
    assert "PASSED: every check (" not in text
    coreml_row = next(line for line in text.splitlines() if line.startswith("coreml "))
    assert coreml_row.rstrip().endswith("pass; not run: tensors, batches, trajectories")


@needs_coremltools
def test_a_flipped_byte_in_the_weight_file_fails_verify(exported, tmp_path):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    package = art / "tinyio.mlpackage"
    _flip_weight_byte(package, "net_stem_fused_weight", 3)
    report = verify(ckpt, art, require="coreml", names=["coreml"], budget=False, **FAST)
    result = next(a for a in report.artifacts if a.name == "coreml")
    assert not report.passed and result.check("file").status == "failed"
    assert "file changed after export" in result.check("file").message
    contents = result.check("contents")
    assert contents.status == "failed"
    assert "weight tensor(s) differ from the model's (net_stem_fused_weight: element 0" in contents.message
    _rehash(art, manifest, "coreml")  # the manifest edited to the tampered package's hash: the weights still tell
    report = verify(ckpt, art, require="coreml", names=["coreml"], budget=False, **FAST)
    result = next(a for a in report.artifacts if a.name == "coreml")
    assert result.check("file").status == "passed" and result.check("contents").status == "failed"
    assert "net_stem_fused_weight" in result.check("contents").message and not report.passed


@needs_coremltools
def test_the_fp16_package_tampered_fails_too(exported, tmp_path):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    package = art / "tinyio.fp16.mlpackage"
    _flip_weight_byte(package, "net_head_fc_6_weight_to_fp16", 1)
    _rehash(art, manifest, "coreml-fp16")
    report = verify(ckpt, art, require="coreml-fp16", names=["coreml-fp16"], budget=False, **FAST)
    contents = next(a for a in report.artifacts if a.name == "coreml-fp16").check("contents")
    assert contents.status == "failed" and "net_head_fc_6_weight" in contents.message


@needs_coremltools
def test_a_package_is_one_artifact_in_the_folder_check(exported, tmp_path):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    report = verify(ckpt, art, require="onnx", budget=False, **FAST)
    folder = next(a for a in report.artifacts if a.name == "folder").check("files")
    assert folder.status == "passed" and folder.details["unexpected"] == []
    assert not any(".mlpackage/" in f["path"] for f in manifest["files"])  # hashed as the artifact, not file by file
    # a file added inside the package changes the package's hash
    (art / "tinyio.mlpackage" / "Data" / "notes.txt").write_text("hi\n")
    report = verify(ckpt, art, require="coreml", names=["coreml"], budget=False, **FAST)
    assert next(a for a in report.artifacts if a.name == "coreml").check("file").status == "failed"
    (art / "tinyio.mlpackage" / "Data" / "notes.txt").unlink()
    # a package the manifest does not list is an unexpected model
    shutil.copytree(art / "tinyio.mlpackage", art / "extra.mlpackage")
    report = verify(ckpt, art, require="onnx", budget=False, **FAST)
    folder = next(a for a in report.artifacts if a.name == "folder").check("files")
    assert folder.status == "failed" and "unexpected model file(s)" in folder.message
    assert "extra.mlpackage/Data/com.apple.CoreML/model.mlmodel" in folder.details["unexpected_models"]
    assert "extra.mlpackage/Manifest.json" in folder.details["unexpected_models"]
    # a deleted package: its file check fails
    remove_artifact(art / "extra.mlpackage")
    remove_artifact(art / "tinyio.fp16.mlpackage")
    report = verify(ckpt, art, require="onnx", budget=False, **FAST)
    art16 = next(a for a in report.artifacts if a.name == "coreml-fp16")
    assert art16.check("file").status == "failed" and "artifact file missing" in art16.check("file").message


def test_tree_sha256_covers_names_and_bytes(tmp_path):
    pkg = tmp_path / "a.mlpackage"
    (pkg / "Data").mkdir(parents=True)
    (pkg / "Manifest.json").write_text("{}")
    (pkg / "Data" / "w.bin").write_bytes(b"\x00\x01")
    first = tree_sha256(pkg)
    copy = tmp_path / "b.mlpackage"
    shutil.copytree(pkg, copy)
    assert tree_sha256(copy) == first  # the folder's own name and times do not count
    (pkg / "Data" / "w.bin").write_bytes(b"\x00\x02")
    assert tree_sha256(pkg) != first
    (pkg / "Data" / "w.bin").write_bytes(b"\x00\x01")
    (pkg / "Data" / "w.bin").rename(pkg / "Data" / "v.bin")
    assert tree_sha256(pkg) != first
    assert artifact_size(copy) == 4 and artifact_sha256(copy) == first


# ------------------------------------------------------------------------------------------ the runner
@pytest.mark.skipif(ON_MAC, reason="Core ML predicts on macOS")
def test_the_runner_says_it_needs_macos(tmp_path):
    (tmp_path / "tinyio.mlpackage").mkdir()
    assert cannot_run_here("coreml") == "needs macOS (Core ML predicts only on Apple platforms)"
    assert cannot_run_here("onnxruntime") is None
    entry = {"name": "coreml", "path": "tinyio.mlpackage", "runtime": "coreml", "batch": 1}
    with pytest.raises(RuntimeError, match=r"cannot run tinyio.mlpackage here: needs macOS \(Core ML predicts only"):
        load_runner(entry, tmp_path)


@needs_coremltools
@pytest.mark.skipif(not ON_MAC, reason="Core ML predicts only on macOS")
def test_the_packages_run_on_macos(exported):  # pragma: no cover - macOS
    ckpt, out, manifest = exported
    model = load_checkpoint(ckpt).model.eval()
    x = np.random.default_rng(0).normal(size=(4, 6, 200)).astype(np.float32)
    with torch.no_grad():
        want = model(torch.from_numpy(x)).numpy()
    for name, tol in (("coreml", 1e-4), ("coreml-fp16", 2e-2)):
        got = load_runner(_entry(manifest, name), out)(x)
        assert got.shape == (4, 2) and np.abs(got - want).max() <= tol
