"""The gate's rules belong to the project: a manifest can only tighten them, and a different model cannot pass.

Fault class "the gate has holes" (issue 15): a manifest tolerance of NaN / negative / non-numeric turned a check
off, 1e9 let anything through, int8's ATE bound was one-sided, and the deploy model with its last Linear scaled
by 1.08 passed in the int8 slot.
"""
import math

import numpy as np
import pytest
from _faults import copy_export, entry, one_line_error, verify_cli, write_manifest

from tinyio_export.data.check_windows import crop_sequences
from tinyio_export.testing import swap_in_scaled_model
from tinyio_export.verify.checks import trajectory_check
from tinyio_export.verify_rules import effective_bounds, int8_error_figures, project_bounds, tolerance_problems


@pytest.mark.parametrize("slot,key,value", [
    ("onnx", "max_abs", float("nan")), ("onnx", "max_abs", -1.0), ("onnx", "max_abs", "0.1"),
    ("onnx", "max_abs", True), ("int8", "ate_change_pct", float("nan")), ("int8", "ate_change_pct", -100.0),
    ("int8", "p50_abs", float("inf")), ("fp16", "ate_change_pct", None),
])
def test_a_tolerance_that_is_not_a_finite_number_refuses_the_manifest(tmp_path, capsys, slot, key, value):
    ckpt, art, manifest = copy_export(tmp_path)
    if value is None:
        entry(manifest, slot)["tolerance"] = [1, 2]  # not even an object
        expected = "tolerance is a list"
    else:
        entry(manifest, slot)["tolerance"][key] = value
        expected = f"tolerance.{key}"
    write_manifest(art, manifest)
    code, _, err = verify_cli(capsys, ckpt, art)
    one_line_error(code, err, expected)


def test_a_looser_tolerance_is_ignored_and_said_so(tmp_path, capsys):
    """fp32 max_abs 1e9 and int8 ate 1e9 in the manifest: the project's bounds apply, the report warns."""
    import onnx
    from onnx import numpy_helper

    from tinyio_export.util.files import file_sha256

    ckpt, art, manifest = copy_export(tmp_path)
    path = art / entry(manifest, "onnx")["path"]
    model = onnx.load(str(path))
    weight = next(i for i in model.graph.initializer if len(i.dims) >= 3)
    array = numpy_helper.to_array(weight).copy()
    array += 0.5  # every tap of one conv: a change far above 1e-4 whatever the small model's random weights
    weight.CopyFrom(numpy_helper.from_array(array, weight.name))
    onnx.save(model, str(path))
    entry(manifest, "onnx").update(sha256=file_sha256(path), size_bytes=path.stat().st_size,
                                   tolerance={"max_abs": 1e9, "ate_change_pct": 1e9})
    entry(manifest, "int8")["tolerance"]["ate_change_pct"] = 1e9
    write_manifest(art, manifest)
    code, out, _ = verify_cli(capsys, ckpt, art)
    assert code == 1, out
    assert "onnx tensors: max |dv|" in out and "> tolerance 0.0001 (fp32)" in out
    warnings = [line for line in out.splitlines() if line.startswith("WARNING:")]
    assert any("onnx tensors" in w and "tolerance.max_abs 1e+09 is looser" in w for w in warnings), out
    assert any("int8 trajectories" in w and "tolerance.ate_change_pct 1e+09 is looser" in w for w in warnings), out


def test_the_manifest_can_tighten_a_bound():
    bounds, notes = effective_bounds("fp32", {"max_abs": 1e-6, "ate_change_pct": 0.01})
    assert bounds == {"max_abs": 1e-6, "ate_change_pct": 0.01} and notes == []
    bounds, notes = effective_bounds("int8", {"p50_abs": 0.01, "p90_abs": 5.0}, speed=1.0)
    assert bounds["p50_abs"] == 0.01 and bounds["p90_abs"] == pytest.approx(0.1) and len(notes) == 1
    assert bounds["max_abs"] == pytest.approx(1.0) and bounds["ate_change_pct"] == 5.0
    assert tolerance_problems({"max_abs": 0.0, "rule": "text is not judged"}) == []
    assert project_bounds("int8", 2.0)["p50_abs"] == pytest.approx(0.1)


def test_int8_error_figures_are_per_window():
    ref = np.zeros((10, 2))
    y = ref.copy()
    y[:, 0] = np.arange(10) / 100.0  # per-window errors 0.00 .. 0.09
    y[9, 1] = -0.5  # the worst window's worse component counts
    figures = int8_error_figures(y, ref)
    assert figures["p50_abs"] == pytest.approx(0.045) and figures["max_abs"] == pytest.approx(0.5)
    assert math.isclose(figures["p90_abs"], np.quantile(np.r_[np.arange(9) / 100.0, 0.5], 0.9))


def test_int8_trajectory_bound_is_two_sided(heldout_crops):
    """An int8 artifact whose mean ATE is 20 % *lower* than the reference's is not the same model either."""
    from tinyio_export.evaluate import evaluate_sequences

    def model(x):
        return np.stack([x[:, 3].mean(axis=1), x[:, 4].mean(axis=1)], axis=1) + 1.0

    result = evaluate_sequences(model, heldout_crops)
    ref = {"mean": {k: v * 1.25 for k, v in result["mean"].items()},
           "sequences": [{**s, "ate": s["ate"] * 1.25} for s in result["sequences"]], "velocities": np.zeros((0, 2))}
    check = trajectory_check({"precision": "int8", "tolerance": {"ate_change_pct": 5.0}}, model, heldout_crops,
                              ref, 200)
    assert check.details["ate_change_pct"] == pytest.approx(-20.0)
    assert check.status == "failed" and "beyond ±5 %" in check.message
    ref_same = {**result, "velocities": np.zeros((0, 2))}
    same = trajectory_check({"precision": "int8"}, model, heldout_crops, ref_same, 200)
    assert same.status == "passed" and same.details["rule"] == "either way"


@pytest.fixture(scope="module")
def heldout_crops():
    from tinyio_export.data.bundled import bundled_sequences_dir
    from tinyio_runtime.ronin import load_sequences

    return crop_sequences(load_sequences(bundled_sequences_dir("heldout")), 40.0, 200)


def test_the_scaled_model_swap_fails_verify(tmp_path, capsys):
    """The issue's swap: last head Linear x 1.08, exported as fp32 ONNX over tinyio.int8.onnx, hash and size
    updated. The file check passes (the hash matches); what the file is and what it computes do not."""
    ckpt, art, _ = copy_export(tmp_path)
    swap_in_scaled_model(ckpt, art, slot="int8", scale=1.08)
    code, out, _ = verify_cli(capsys, ckpt, art, "--json")
    import json

    report = json.loads(out)
    assert code == 1 and not report["passed"]
    int8 = next(a for a in report["artifacts"] if a["name"] == "int8")
    status = {c["name"]: c for c in int8["checks"]}
    assert status["file"]["status"] == "passed"
    assert status["contents"]["status"] == "failed" and "the file is fp32" in status["contents"]["message"]
    tensors = status["tensors"]
    assert tensors["status"] == "failed", tensors["message"]
    assert "median per-window |dv|" in tensors["message"]
    # and the real int8 file of the same export passes the same rules
    clean = next(a for a in copy_export(tmp_path / "clean")[2]["artifacts"] if a["name"] == "int8")
    assert clean["tolerance"]["p50_abs"] > 0 and clean["tolerance"]["p90_abs"] >= clean["tolerance"]["p50_abs"]
