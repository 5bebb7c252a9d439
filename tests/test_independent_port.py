"""A port written from docs/streaming-contract.md alone conforms to the kit, and the kit catches the porting bugs of
issue 22 for every precision it carries (fp32, fp16, int8).

The port is tests/independent_port.py (numpy and onnxruntime: none of tinyio_runtime's pipeline code); each bug is
one change of it (independent_port.BUGS). The kit is the one the tests' small export writes (test_export.small_export,
a small random-weight TinyIO exported in every format). The check is tinyio_runtime.conformance's, as
`tinyio-export conformance check` runs it.
"""
import json

import numpy as np
import onnx
import pytest
from independent_port import BUGS, port_outputs
from test_export import small_export

from tinyio_export.cli import main
from tinyio_runtime.conformance import check_outputs

PRECISIONS = ["fp32", "fp16", "int8"]

# Where each bug shows when the port gives everything (windows, the windows it builds, counters, the stream's
# trajectory with vx, vy): the checks that must fail, whatever the precision
CAUGHT_BY = {
    "swap_gyro_accel": {"inputs", "trajectory"},
    "countdown_late": {"inputs", "trajectory"},  # every time stamp 5 ms late, every window one sample late
    "window_before_newest": {"inputs"},  # the windows it builds; its outputs move less than int8's bound
    "positions_float32": {"trajectory"},  # each row against the previous one plus its own velocity
    "time_float32": {"inputs"},  # interpolation weights off; the grid times only on the long segment
    "quat_w_last": {"inputs", "trajectory"},
    "timestamps_ms": {"counters", "trajectory"},  # every step a gap: no estimate at all
    "no_resampling": {"inputs", "trajectory", "counters"},
    "nan_held": {"inputs", "counters"},  # the fault is inside the walk: the windows around it differ
}


@pytest.fixture(scope="module")
def kit_dir():
    return small_export()[3] / "conformance"


def _check(kit_dir, tmp_path, outputs, name="port.json"):
    path = tmp_path / name
    path.write_text(json.dumps(outputs))
    return check_outputs(kit_dir, [path])


def _failing(result):
    return {c.section for c in result.comparisons if not c.conforms}


@pytest.mark.parametrize("precision", PRECISIONS)
def test_the_independent_port_conforms_from_samples_and_events(kit_dir, tmp_path, capsys, precision):
    outputs = port_outputs(kit_dir, precision, long=precision == "fp32")  # the long segment: 12000 inferences
    result = _check(kit_dir, tmp_path, outputs)
    assert result.passed, [d.message() for d in result.differences]
    sections = {c.section for c in result.comparisons}
    assert sections == {"windows", "inputs", "counters", "trajectory"} | ({"long"} if "long" in outputs else set())
    inputs = next(c for c in result.comparisons if c.section == "inputs" and c.precision == "stream")
    assert inputs.rows == 16 and inputs.margins["values"]["ratio"] <= 1.0  # value by value, within float rounding
    events = port_outputs(kit_dir, precision, source="events", long=False)  # the merge of §3 too
    result = _check(kit_dir, tmp_path, events, "events.json")
    assert result.passed, [d.message() for d in result.differences]
    assert any(c.section == "counters" and c.precision == "events" and c.rows >= 15 for c in result.comparisons)
    # the command prints every comparison's margins on a pass
    code = main(["conformance", "check", str(tmp_path / "events.json"), "--kit", str(kit_dir)])
    text = capsys.readouterr().out
    assert code == 0 and f"trajectory {precision}: 3" in text and " worst " in text and "tolerance" in text
    assert ("advice: check the pipeline with the fp32 model too" in text) == (precision != "fp32")


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("bug", BUGS)
def test_every_porting_bug_is_caught(kit_dir, tmp_path, bug, precision):
    outputs = port_outputs(kit_dir, precision, bug=bug, long=False)
    result = _check(kit_dir, tmp_path, outputs)
    assert not result.passed
    assert CAUGHT_BY[bug] <= _failing(result), (bug, _failing(result))


def test_the_long_segment_catches_float32_time_and_positions(kit_dir, tmp_path, capsys):
    """Relative time in float32 leaves the 20 s stream's trajectory within its bounds (its grid times are off by
    < 1e-6 s there) and positions in float32 are within them without each row's velocity; over the 10-minute
    segment both are far outside."""
    for bug, columns in (("time_float32", ("t",)), ("positions_float32", ("x = x_prev + vx * step / rate",
                                                                         "y = y_prev + vy * step / rate"))):
        outputs = port_outputs(kit_dir, "fp32", bug=bug)
        short = {"trajectory": {"fp32": [row[:3] for row in outputs["trajectory"]["fp32"]]}}
        assert _check(kit_dir, tmp_path, short).passed  # the short stream's t, x, y alone miss both
        result = _check(kit_dir, tmp_path, {"long": outputs["long"]})
        assert not result.passed and result.difference.section == "long"
        assert result.difference.column in columns, result.difference.message()
        worst = next(c for c in result.comparisons if c.section == "long").margins
        key = "t at checkpoints" if bug == "time_float32" else "integration x/y"
        assert worst[key]["ratio"] > 2.0  # not at the edge of the bound: well outside it
    code = main(["conformance", "check", str(tmp_path / "port.json"), "--kit", str(kit_dir)])
    text = capsys.readouterr().out
    assert code == 1 and "DIFFERS: long fp32: row " in text and " values outside]" in text


def test_a_late_countdown_prints_full_precision_times_and_every_difference(kit_dir, tmp_path, capsys):
    outputs = port_outputs(kit_dir, "fp32", bug="countdown_late", long=False)
    (tmp_path / "port.json").write_text(json.dumps(outputs))
    code = main(["conformance", "check", str(tmp_path / "port.json"), "--kit", str(kit_dir)])
    text = capsys.readouterr().out
    expected = np.loadtxt(kit_dir / "trajectory_fp32.csv", delimiter=",", skiprows=1)
    t_kit, t_port = float(expected[0, 0]), outputs["trajectory"]["fp32"][0][0]
    assert code == 1 and f"t: expected {t_kit!r}, got {t_port!r}" in text and repr(t_kit) != repr(t_port)
    assert "e+09" not in text  # 1765000001.005 and 1765000001.01, not 1.765e+09 twice
    differences = [line for line in text.splitlines() if line.startswith("DIFFERS: ")]
    assert any(line.startswith("DIFFERS: inputs stream") for line in differences)
    assert any(line.startswith("DIFFERS: trajectory fp32") for line in differences)  # not only the first
    rows = len(expected)
    assert f"[{rows} of {rows} values outside]" in text  # every time stamp, counted


def test_another_fp16_or_int8_file_of_the_checkpoint_fails(kit_dir, tmp_path):
    """A port must run the very file the kit names: the same checkpoint's fp16 with one more node in float32 or the
    fp32 file in its place, or its int8 quantized on other windows, fails the windows check."""
    from tinyio_export.quantize import convert_fp16, pre_process, quantize_qdq

    folder = kit_dir.parent
    fp32 = folder / "tinyio.onnx"
    meta = {p.key: p.value for p in onnx.load(str(folder / "tinyio.fp16.onnx")).metadata_props}
    first_node = onnx.load(str(fp32)).graph.node[0].name
    convert_fp16(fp32, tmp_path / "other.fp16.onnx", meta, keep_float=[first_node])
    windows = np.array(json.loads((kit_dir / "windows.json").read_text())["inputs"], np.float32)
    rng = np.random.default_rng(1)
    calibration = (windows[8:] + rng.normal(0, 0.05, windows[8:].shape)).astype(np.float32)
    pre = pre_process(fp32, tmp_path / "pre.onnx")
    quantize_qdq(pre, tmp_path / "other.int8.onnx", calibration, activation_type="QUInt8", method="MinMax")
    # (the fp32 file in int8's place: on this small random model int8 is within 3.4e-4 m/s of fp32, inside its
    # noise bound; on the bundled checkpoint it fails by the median: 0.037 m/s > 0.028, docs/streaming-contract.md)
    for precision, other in (("fp16", tmp_path / "other.fp16.onnx"), ("fp16", fp32),
                             ("int8", tmp_path / "other.int8.onnx")):
        own = port_outputs(kit_dir, precision, long=False)
        assert _check(kit_dir, tmp_path, {"windows": own["windows"]}).passed
        outputs = port_outputs(kit_dir, precision, long=False, model_path=other)
        result = _check(kit_dir, tmp_path, {"windows": outputs["windows"]})
        assert not result.passed and result.difference.section == "windows", (precision, other.name)
