"""`verify`: a clean export passes; every check fails when its thing is tampered with, with the right message.

One export of a small random-weight TinyIO per session (every format this machine can write); each test
copies the folder (or the part of it it needs) before tampering.
"""
import json
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, VerifyReport, save_checkpoint, verify
from tinyio_export.cli import main
from tinyio_export.data.check_windows import (
    ACCEL_FULL_SCALE,
    GYRO_FULL_SCALE,
    crop_sequences,
    edge_case_windows,
    select_windows,
)
from tinyio_export.testing import assert_parity
from tinyio_export.util.files import file_sha256
from tinyio_export.verify import Check
from tinyio_export.verify.checks import trajectory_check

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(2, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)
OTHER = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(1, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)
FAST = {"windows": 64, "trajectory_seconds": 40.0}
CLI_FAST = ["--windows", "64", "--seconds", "40"]


def _checkpoint(path: Path, config: TinyIOConfig = SMALL, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    return save_checkpoint(path, randomize_batchnorm(TinyIO(config), seed=seed).eval())


@pytest.fixture(scope="session")
def heldout():
    from tinyio_export.data.bundled import bundled_sequences_dir
    from tinyio_runtime.ronin import load_sequences

    return load_sequences(bundled_sequences_dir("heldout"))


@pytest.fixture(scope="session")
def exported():
    """(checkpoint, artifact dir, manifest) of the session's one export of a small random-weight model (every
    format: test_export.small_export); tests change copies of it, never the folder itself."""
    from test_export import small_export

    _, ckpt, _, out, manifest = small_export()
    assert manifest["artifacts"], manifest
    return ckpt, out, json.loads((out / "manifest.json").read_text())


def _copy(exported, tmp_path: Path, only: tuple[str, ...] | None = ("onnx",)) -> tuple[Path, dict]:
    """A copy of the export folder whose manifest lists only `only` (all with None)."""
    _, src, manifest = exported
    dst = tmp_path / "artifacts"
    shutil.copytree(src, dst)
    manifest = json.loads(json.dumps(manifest))
    if only is not None:
        manifest["artifacts"] = [a for a in manifest["artifacts"] if a["name"] in only]
        manifest["skipped"], manifest["failed"] = [], []
    _write_manifest(dst, manifest)
    return dst, manifest


def _write_manifest(directory: Path, manifest: dict) -> None:
    (directory / "manifest.json").write_text(json.dumps(manifest, indent=2))


def _entry(manifest: dict, name: str) -> dict:
    return next(a for a in manifest["artifacts"] if a["name"] == name)


def _change_one_onnx_weight(path: Path) -> None:
    """Add 1.0 to one weight of the first conv (the input layer: every output depends on it)."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    inits = {i.name: i for i in model.graph.initializer}
    conv = next(n for n in model.graph.node if n.op_type == "Conv")
    weight = inits[conv.input[1]]
    array = numpy_helper.to_array(weight).copy()
    array.flat[array.size // 2] += 1.0
    weight.CopyFrom(numpy_helper.from_array(array, weight.name))
    onnx.save(model, str(path))


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main(["verify", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------------------------ clean
def test_clean_export_passes_every_check(exported, heldout):
    ckpt, out, manifest = exported
    report = verify(ckpt, out, data=heldout, **FAST)
    assert isinstance(report, VerifyReport) and report.passed, report.failures()
    names = {a["name"] for a in manifest["artifacts"]}
    checked = {a.name: a for a in report.artifacts}
    assert names <= set(checked)
    for name in names:
        art = checked[name]
        assert [c.name for c in art.checks] == ["file", "contents", "structure", "tensors", "batches", "trajectories"]
        # a .pte's contents are not read (docs/ci.md): that check is skipped, named, never passed
        uninspected = {"contents"} if art.runtime == "executorch" else set()
        # a Core ML package is not run off macOS: its parity checks are skipped and named, never passed
        not_here = ({"tensors", "batches", "trajectories"} if art.runtime == "coreml" and sys.platform != "darwin"
                    else set())
        assert all(c.status == "passed" for c in art.checks if c.name not in uninspected | not_here), \
            (name, [c.message for c in art.checks])
        assert all(art.check(c).status == "skipped" and "not inspected" in art.check(c).message for c in uninspected)
        assert all(art.check(c).status == "skipped" and art.check(c).message.startswith("not run here: needs macOS")
                   for c in not_here)
        assert sorted(art.not_run) == sorted(uninspected | not_here)
        if not_here:
            continue
        t = art.check("tensors").details
        assert t["windows"] >= 12 and t["edge_windows"] == 8
        assert "real_vs_fp64" in t and "real_vs_fp32" in t
        if art.precision == "fp32":
            assert t["real_vs_fp32"]["max_abs"] <= 1e-4
        traj = art.check("trajectories").details
        assert traj["reference_mean"]["ate"] > 0 and np.isfinite(traj["ate_change_pct"])
    for item in manifest.get("skipped", []):
        assert checked[item["name"]].status == "skipped"
    assert report.source.passed and "match" in report.source.message
    assert report.budget is not None and report.budget.passed
    assert report.reference["fp32_vs_fp64_real"]["max_abs"] < 1e-5
    json.dumps(report.to_dict())  # JSON-safe


def test_cli_outputs_table_json_junit_markdown(exported, tmp_path, capsys):
    ckpt, out, manifest = exported
    junit, md = tmp_path / "ci" / "verify.xml", tmp_path / "verify.md"
    code, text, _ = _run(capsys, ckpt, out, *CLI_FAST, "--junit", junit, "--report", md)
    assert code == 0, text
    for a in manifest["artifacts"]:
        verdict = "pass"  # a skipped check is named in the verdict, never folded into "pass"
        if a["runtime"] == "executorch":
            verdict = "pass; not run: contents"
        elif a["runtime"] == "coreml" and sys.platform != "darwin":
            verdict = "pass; not run: tensors, batches, trajectories"
        rows = [line.rstrip() for line in text.splitlines() if line.startswith(a["name"] + " ")]
        assert any(row.endswith(verdict) for row in rows), text
    assert "ΔATE" in text and "budget of the deploy model" in text and "PASSED" in text
    suite = ET.parse(junit).getroot().find("testsuite")
    cases = suite.findall("testcase")
    assert int(suite.get("failures")) == 0 and int(suite.get("tests")) == len(cases)
    assert len(cases) >= 3 * len(manifest["artifacts"]) + 1 + 3
    assert {c.get("classname") for c in cases} >= {f"verify.{a['name']}" for a in manifest["artifacts"]} | {
        "verify.budget"
    }
    assert "| artifact |" in md.read_text() and "passed" in md.read_text()
    code, text, _ = _run(capsys, ckpt, out, *CLI_FAST, "--json")
    data = json.loads(text)
    assert code == 0 and data["passed"] is True and data["failures"] == []


def test_assert_parity_passes_and_lists_failures(exported, tmp_path, heldout):
    ckpt, out, _ = exported
    assert assert_parity(ckpt, out, data=heldout, **FAST).passed
    art, manifest = _copy(exported, tmp_path, only=("onnx", "torchscript"))
    (art / _entry(manifest, "torchscript")["path"]).unlink()
    _change_one_onnx_weight(art / _entry(manifest, "onnx")["path"])
    with pytest.raises(AssertionError) as info:
        assert_parity(ckpt, art, data=heldout, **FAST)
    message = str(info.value)
    assert "onnx file: file changed after export" in message and "onnx tensors: max |dv|" in message
    assert "torchscript file: artifact file missing" in message


# ------------------------------------------------------------------------------------- tampering
def test_changed_weight_with_fixed_hash_is_caught_by_the_tensor_check(exported, tmp_path, capsys):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    path = art / _entry(manifest, "onnx")["path"]
    _change_one_onnx_weight(path)
    # a manifest cannot loosen the fp32 tolerance: verify holds fp32 to 1e-4 whatever it says
    _entry(manifest, "onnx").update(
        sha256=file_sha256(path), size_bytes=path.stat().st_size, tolerance={"max_abs": 10.0}
    )
    _write_manifest(art, manifest)
    junit = tmp_path / "v.xml"
    code, text, _ = _run(capsys, ckpt, art, *CLI_FAST, "--junit", junit)
    assert code == 1, text
    assert "onnx tensors: max |dv|" in text and "> tolerance 0.0001 (fp32)" in text
    assert "onnx file:" not in text  # the hash matches: only the tensors (and the ATE) tell
    failures = {c.get("name"): c.find("failure") for c in ET.parse(junit).iter("testcase")
                if c.get("classname") == "verify.onnx"}
    assert failures["file"] is None and failures["tensors"] is not None
    assert "max |dv|" in failures["tensors"].get("message")


def test_changed_weight_without_new_hash_is_caught_by_the_hash_check(exported, tmp_path, heldout):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    _change_one_onnx_weight(art / _entry(manifest, "onnx")["path"])
    report = verify(ckpt, art, data=heldout, budget=False, **FAST)
    onnx = report.artifacts[0]
    assert not report.passed and onnx.check("file").status == "failed"
    assert "file changed after export: sha256" in onnx.check("file").message


def test_edited_manifest_hash_fails(exported, tmp_path, capsys):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    _entry(manifest, "onnx")["sha256"] = "0" * 64
    _write_manifest(art, manifest)
    code, text, _ = _run(capsys, ckpt, art, *CLI_FAST)
    assert code == 1 and "onnx file: file changed after export" in text and "manifest 000000000000" in text
    assert "onnx tensors" not in text  # the file itself is fine


def test_deleted_artifact_fails(exported, tmp_path, capsys):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path, only=("onnx", "torchscript"))
    (art / _entry(manifest, "onnx")["path"]).unlink()
    junit = tmp_path / "v.xml"
    code, text, _ = _run(capsys, ckpt, art, *CLI_FAST, "--junit", junit)
    assert code == 1 and "onnx file: artifact file missing" in text
    assert any(line.startswith("torchscript") and line.rstrip().endswith("pass") for line in text.splitlines())
    cases = {c.get("name"): c for c in ET.parse(junit).iter("testcase") if c.get("classname") == "verify.onnx"}
    assert cases["file"].find("failure") is not None and cases["tensors"].find("skipped") is not None


def _rename_stem(directory: Path, manifest: dict, old: str, new: str) -> None:
    """Rename every `old.*` file of an export folder to `new.*`, the manifest's paths and hashes following."""
    for path in sorted(directory.glob(f"{old}.*")):
        path.rename(directory / (new + path.name[len(old):]))
    for item in manifest["artifacts"] + manifest["files"]:
        if item["path"].startswith(old + "."):
            item["path"] = new + item["path"][len(old):]
    for entry in manifest["artifacts"]:
        if "required_operators_config" in entry:
            entry["required_operators_config"] = new + entry["required_operators_config"][len(old):]
    _write_manifest(directory, manifest)


def test_an_rresnet_export_passes_with_rresnet_names(heldout):
    from test_export import small_rresnet_export

    _, ckpt, out, manifest = small_rresnet_export()
    report = verify(ckpt, out, data=heldout, budget=False, **FAST)
    assert report.passed, report.failures()
    checked = {a.name: a for a in report.artifacts}
    for entry in manifest["artifacts"]:
        assert entry["path"].startswith("rresnet.") and checked[entry["name"]].check("contents").status != "failed"
    assert checked["folder"].check("files").status == "passed"


def test_files_renamed_to_the_other_architectures_stem_fail(heldout, exported, tmp_path, capsys):
    from test_export import small_rresnet_export

    _, ckpt, src, manifest = small_rresnet_export()
    art = tmp_path / "rresnet-as-tinyio"
    shutil.copytree(src, art)
    manifest = json.loads(json.dumps(manifest))
    _rename_stem(art, manifest, "rresnet", "tinyio")
    code, text, _ = _run(capsys, ckpt, art, *CLI_FAST)
    assert code == 1, text
    for entry in manifest["artifacts"]:
        if entry["name"] == "executorch":
            continue
        line = (f"{entry['name']} contents: {entry['path']}: named for tinyio, but the manifest's architecture is "
                f"r-resnet (its {entry['name']} file is rresnet{entry['path'][len('tinyio'):]})")
        assert line in text, (entry["name"], text)
    assert "its operator config tinyio.required_operators.config is not the r-resnet export's" in text
    # and the other way round: a TinyIO export's files named rresnet.*
    tiny_ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path / "tinyio-as-rresnet", only=("onnx",))
    _rename_stem(art, manifest, "tinyio", "rresnet")
    report = verify(tiny_ckpt, art, data=heldout, budget=False, require="onnx", **FAST)
    contents = next(a for a in report.artifacts if a.name == "onnx").check("contents")
    assert not report.passed and contents.status == "failed"
    assert contents.message == ("rresnet.onnx: named for r-resnet, but the manifest's architecture is tinyio "
                                "(its onnx file is tinyio.onnx)")


def test_checkpoint_of_another_config_fails(exported, tmp_path, capsys):
    _, out, _ = exported
    other = _checkpoint(tmp_path / "other.pt", OTHER)
    art, _ = _copy(exported, tmp_path)
    code, text, _ = _run(capsys, other, art, *CLI_FAST)
    assert code == 1
    assert "artifacts were exported from another checkpoint" in text and "checkpoint of another config" in text
    assert "stage_depths" in text


def test_retrained_checkpoint_of_the_same_config_fails(exported, tmp_path, heldout):
    _, out, _ = exported
    retrained = _checkpoint(tmp_path / "retrained.pt", SMALL, seed=1)
    report = verify(retrained, out, data=heldout, budget=False, names=["onnx"], **FAST)
    assert not report.passed and "artifacts were exported from another checkpoint" in report.source.message
    assert "another config" not in report.source.message
    assert report.artifacts[0].check("tensors").status == "failed"  # and the outputs differ, too


def test_int8_ate_bound_and_failed_exports_are_enforced(exported, tmp_path, heldout):
    ckpt, _, manifest = exported
    if not any(a["name"] == "int8" for a in manifest["artifacts"]):
        pytest.skip("no int8 artifact in this export (its export failed: the manifest's `failed` says why)")
    art, manifest = _copy(exported, tmp_path, only=("int8",))
    int8 = _entry(manifest, "int8")
    int8["tolerance"]["ate_change_pct"] = 0.0  # the manifest may tighten the project's 5 %: any change fails
    manifest["failed"] = [{"name": "fp16", "error": "convert_float_to_float16 raised"}]
    _write_manifest(art, manifest)
    report = verify(ckpt, art, data=heldout, budget=False, **FAST)
    checks = {a.name: a for a in report.artifacts}
    traj = checks["int8"].check("trajectories")
    assert traj.status == "failed" and "beyond ±0 %" in traj.message
    assert (
        checks["fp16"].check("export").status == "failed" and "export failed" in checks["fp16"].check("export").message
    )


def test_trajectory_check_catches_a_velocity_scale(heldout):
    """A runner 1 % off in speed passes no fp32 trajectory check (bound 0.1 %)."""
    seqs = crop_sequences(heldout, 40.0, 200)

    def ref_model(x):
        return np.stack([x[:, 3].mean(axis=1), x[:, 4].mean(axis=1)], axis=1) + 1.0

    from tinyio_export.evaluate import evaluate_sequences

    ref = evaluate_sequences(ref_model, seqs)
    ref["velocities"] = np.zeros((0, 2))
    entry = {"precision": "fp32"}
    assert trajectory_check(entry, ref_model, seqs, ref, 200).status == "passed"
    bad = trajectory_check(entry, lambda x: ref_model(x) * 1.01, seqs, ref, 200)
    assert bad.status == "failed" and "beyond ±0.1 %" in bad.message


def test_over_budget_fails(exported, tmp_path, capsys):
    ckpt, _, _ = exported
    art, _ = _copy(exported, tmp_path)
    budget = tmp_path / "budget.toml"
    budget.write_text('arch = "tinyio"\n[limits]\nparams = 100\nflops = 1e9\npeak_memory_mb = 100\n')
    code, text, _ = _run(capsys, ckpt, art, *CLI_FAST, "--budget", budget)
    assert code == 1 and "budget params:" in text and "> limit 100" in text and "OVER" in text


# -------------------------------------------------------------------------------- unusable input
@pytest.mark.parametrize("case", ["no_manifest", "bad_json", "bad_schema", "no_dir", "bad_checkpoint",
                                  "no_checkpoint", "bad_budget", "bad_data"])
def test_unusable_input_exits_2(exported, tmp_path, capsys, case):
    ckpt, _, _ = exported
    art, manifest = _copy(exported, tmp_path)
    args, expect = [ckpt, art], ""
    if case == "no_manifest":
        (art / "manifest.json").unlink()
        expect = "no manifest"
    elif case == "bad_json":
        (art / "manifest.json").write_text("{not json")
        expect = "not valid JSON"
    elif case == "bad_schema":
        del _entry(manifest, "onnx")["sha256"]
        manifest["schema"] = 7
        _write_manifest(art, manifest)
        expect = "invalid manifest: schema is 7"
    elif case == "no_dir":
        args[1], expect = tmp_path / "nowhere", "no such artifact directory"
    elif case == "bad_checkpoint":
        args[0] = tmp_path / "garbage.pt"
        args[0].write_bytes(b"not a checkpoint")
        expect = "garbage.pt: "
    elif case == "no_checkpoint":
        args[0], expect = tmp_path / "missing.pt", "no such checkpoint file"
    elif case == "bad_budget":
        args += ["--budget", tmp_path / "missing.toml"]
        expect = "no such budget file"
    elif case == "bad_data":
        args += ["--data", tmp_path]
        expect = "no RoNIN sequence folders"
    code, out, err = _run(capsys, *args, *CLI_FAST)
    assert code == 2, (out, err)
    assert expect in err and "Traceback" not in err


# ---------------------------------------------------------------------------------------- inputs
def test_edge_cases_cover_the_sensor_ranges():
    names, x = edge_case_windows(200)
    assert x.shape == (len(names), 6, 200) and x.dtype == np.float32
    assert np.isclose(x[:, 3:].max(), ACCEL_FULL_SCALE) and np.isclose(x[:, 3:].min(), -ACCEL_FULL_SCALE)
    assert np.isclose(x[:, :3].max(), GYRO_FULL_SCALE) and np.isclose(x[:, :3].min(), -GYRO_FULL_SCALE)
    assert abs(ACCEL_FULL_SCALE - 156.9) < 0.1 and abs(GYRO_FULL_SCALE - 34.9) < 0.1
    assert not x[names.index("zeros")].any()
    steps = [x[i] for i, n in enumerate(names) if n.startswith("step")]
    assert steps and all((w[:, 0] != w[:, -1]).any() for w in steps)


def test_real_windows_are_seeded_and_hold_each_channels_extremes(heldout):
    a, info = select_windows(heldout, 200, 64, seed=0)
    b, _ = select_windows(heldout, 200, 64, seed=0)
    c, _ = select_windows(heldout, 200, 64, seed=1)
    assert np.array_equal(a, b) and not np.array_equal(a, c) and len(a) == 64
    from tinyio_runtime.ronin import make_windows

    pool = np.concatenate([make_windows(s, 200, 50)[0] for s in heldout])
    assert np.allclose(a.max(axis=(0, 2)), pool.max(axis=(0, 2))) and np.allclose(
        a.min(axis=(0, 2)), pool.min(axis=(0, 2))
    )
    assert "min/max" in info["description"]
    seqs = crop_sequences(heldout, 120.0, 200)
    assert 100 <= sum(s.duration for s in seqs) <= 125 and len(seqs) == 2


def test_check_statuses():
    assert Check("x", "skipped", "").passed and not Check("x", "failed", "").passed


def test_the_exported_int8_tolerances_draw_no_warning_from_verifys_defaults(exported):
    """The export caps each int8 tolerance at the project's rule for verify's default windows: a looser one would
    only be ignored, with a warning the user cannot act on."""
    ckpt, out, manifest = exported
    report = verify(ckpt, out, names=["int8"], require="int8", budget=False)
    int8 = next(a for a in report.artifacts if a.name == "int8")
    assert int8.check("tensors").status == "passed", int8.check("tensors").message
    assert int8.check("tensors").details["warnings"] == []
