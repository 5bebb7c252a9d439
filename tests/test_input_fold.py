"""The input fold (export.input_fold): exact in real numbers, on any first conv, in every CPU form, and the nodes
int8 keeps float in a folded graph."""
import numpy as np
import pytest
import torch
from torch import nn

from tinyio_export.export.cpu_form import to_cpu_form
from tinyio_export.export.input_fold import InputAffineConv, fold_input_affine, input_statistics
from tinyio_export.forms import CPU_CONV1D_FOLDED, CPU_INT8_FOLDED
from tinyio_export.nets.config import RResNetConfig, TinyIOConfig
from tinyio_export.nets.rresnet import RResNet
from tinyio_export.nets.tinyio import TinyIO
from tinyio_export.reparam import reparameterize

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16, 16), stage_depths=(1, 1, 1), end_width=32,
                     head_transition=16, head_fc=32)


def _imu(batch: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    """Random windows shaped like the contract's: small gyro, accel around gravity on its last axis."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, 6, 200, generator=g, dtype=dtype)
    x[:, :3] *= 0.5
    x[:, 3:] *= 2.0
    x[:, 5] += 9.8
    return x


def _random_offsets(seed: int) -> tuple[list[float], list[float]]:
    rng = np.random.default_rng(seed)
    return list(rng.normal(0, 3, 6)), list(2.0 ** rng.integers(-3, 4, 6) * rng.uniform(0.5, 1.5, 6))


@pytest.mark.parametrize("conv", [
    nn.Conv1d(6, 5, 3, 1, 1), nn.Conv1d(6, 4, 7, 2, 3, bias=False), nn.Conv1d(6, 3, 5, 1, 0),
    nn.Conv2d(6, 5, (1, 3), (1, 2), (0, 1)),
])
def test_affine_conv_is_the_same_conv_to_1e9_in_float64(conv):
    conv = conv.double().eval()
    offset, scale = _random_offsets(1)
    folded = InputAffineConv(conv, offset, scale).double()
    x = _imu(4, 2)
    if isinstance(conv, nn.Conv2d):
        x = x.unsqueeze(2)
    with torch.no_grad():
        want, got = conv(x), folded(x)
    assert got.shape == want.shape
    assert float((got - want).abs().max()) <= 1e-9 * (1 + float(want.abs().max()))
    # the shift is applied after the zero padding: without that the edges would differ, so the check can fail
    assert float(want[..., 0].abs().max()) > 0


def test_affine_conv_refuses_what_it_cannot_fold():
    with pytest.raises(ValueError, match="zero-padded"):
        InputAffineConv(nn.Conv1d(6, 4, 3, padding=1, padding_mode="reflect"), [0.0] * 6, [1.0] * 6)
    with pytest.raises(ValueError, match="6 finite values"):
        InputAffineConv(nn.Conv1d(6, 4, 3, padding=1), [0.0] * 5, [1.0] * 6)
    with pytest.raises(ValueError, match="scale > 0"):
        InputAffineConv(nn.Conv1d(6, 4, 3, padding=1), [0.0] * 6, [1.0] * 5 + [0.0])
    with pytest.raises(ValueError, match="last axis"):
        InputAffineConv(nn.Conv2d(6, 4, 3, padding=1), [0.0] * 6, [1.0] * 6)


SMALL_RRESNET = RResNetConfig(base_width=8, group_sizes=(1, 1, 1, 1), head_transition=8, head_fc=16)


@pytest.mark.parametrize("build", [lambda: TinyIO(SMALL), lambda: RResNet(SMALL_RRESNET)])
def test_folded_models_compute_the_deploy_models_outputs(build):
    torch.manual_seed(0)
    model = build().eval()
    for m in model.modules():  # BatchNorm statistics that move the outputs, so the check can fail
        if isinstance(m, nn.BatchNorm1d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.5, 2)
    deploy = reparameterize(model).double()
    offset, scale = _random_offsets(3)
    folded = fold_input_affine(deploy, offset, scale)
    assert sum(isinstance(m, InputAffineConv) for m in folded.modules()) == 1
    assert not any(isinstance(m, InputAffineConv) for m in deploy.modules())  # the input model is untouched
    x = _imu(3, 4)
    with torch.no_grad():
        want = deploy(x)
        assert float((folded(x) - want).abs().max()) <= 1e-9 * (1 + float(want.abs().max()))
        for form in (CPU_INT8_FOLDED, CPU_CONV1D_FOLDED):  # the CPU forms keep the fold and its numbers
            cpu = to_cpu_form(folded, form).double()
            assert float((cpu(x) - want).abs().max()) <= 1e-9 * (1 + float(want.abs().max()))


def test_a_form_with_the_fold_folds_an_unfolded_model_with_the_contracts_constants():
    deploy = reparameterize(TinyIO(SMALL).eval()).double()
    cpu = to_cpu_form(deploy, CPU_INT8_FOLDED).double()
    affine = [m for m in cpu.modules() if isinstance(m, InputAffineConv)]
    assert len(affine) == 1 and float(affine[0].shift[5]) == -9.8046875 / 4.0
    x = _imu(2, 5)
    with torch.no_grad():
        assert float((cpu(x) - deploy(x)).abs().max()) <= 1e-9


def test_input_statistics_centre_each_channel_and_scale_by_powers_of_two():
    x = _imu(16, 6).numpy()
    offset, scale = input_statistics(x)
    assert offset[5] == pytest.approx(9.8, abs=0.05) and all(abs(o) < 0.1 for o in offset[:5])
    assert all(np.log2(s) == round(np.log2(s)) for s in scale)
    assert scale[:3] == [0.5] * 3 and scale[3:] == [2.0] * 3
    assert all(float(np.float16(o)) == o for o in offset)
    bad = x.copy()
    bad[0, 0, 0] = np.nan
    assert input_statistics(bad) == input_statistics(None)  # non-finite data: the contract's constants
    assert input_statistics(None)[0][5] == float(np.float16(9.80665))  # exact in fp16


def test_int8_keeps_the_folds_ops_on_the_raw_input_float_and_quantizes_the_conv_behind_them(tmp_path):
    """In a folded graph the Pad, Mul and Add read raw IMU values (one uint8 scale cannot serve them): they stay
    float, and the stem conv behind them, reading the centred, scaled input, is quantized."""
    import onnx

    from tinyio_export.export.onnx import export_onnx
    from tinyio_export.quantize import always_float_nodes, pre_process, quantize_qdq

    deploy = reparameterize(TinyIO(SMALL).eval())
    probe = _imu(8, 7, torch.float32).numpy()
    source = tmp_path / "folded.onnx"
    export_onnx(deploy, source, {}, probe, tmp_path, graph_form=CPU_INT8_FOLDED)
    pre = pre_process(source, tmp_path / "pre.onnx")
    nodes = {n.name: n for n in onnx.load(str(pre)).graph.node}
    kept = always_float_nodes(pre)
    assert sorted(nodes[n].op_type for n in kept if not n.startswith("channel_mean")) == ["Add", "Mul", "Pad"]
    q = onnx.load(str(quantize_qdq(pre, tmp_path / "q.onnx", probe, activation_type="QUInt8", method="MinMax")))
    add_out = next(nodes[n].output[0] for n in kept if nodes[n].op_type == "Add")
    readers = [n.op_type for n in q.graph.node if add_out in n.input]
    assert readers == ["QuantizeLinear"]  # the stem conv reads the fold's output through Q/DQ
    raw = {"imu"} | {o for n in q.graph.node if n.name in kept for o in n.output}
    assert not [n for n in q.graph.node if n.op_type == "QuantizeLinear" and n.input[0] in raw - {add_out}]


def test_the_recipe_writes_the_same_file_every_time_without_a_search(tmp_path):
    """One fixed recipe, no timing or ATE choice: two runs on the same windows write the same bytes; a criterion it
    misses writes nothing (the caller then falls back to the search)."""
    from tinyio_export.export.onnx import export_onnx
    from tinyio_export.quantize import INT8_RECIPE, pre_process, quantize_int8_recipe

    deploy = reparameterize(TinyIO(SMALL).eval())
    windows = _imu(32, 8, torch.float32).numpy()
    source = tmp_path / "folded.onnx"
    export_onnx(deploy, source, {}, windows[:8], tmp_path, graph_form=CPU_INT8_FOLDED)
    pre = pre_process(source, tmp_path / "pre.onnx")
    outs, reports = [], []
    for i in range(2):
        out = tmp_path / f"recipe-{i}.onnx"
        reports.append(quantize_int8_recipe(pre, out, windows, ate_fn=lambda p: 1.0, workdir=tmp_path / f"w{i}",
                                            reference_path=source, metadata={}, tolerance_pct=5.0, latency_runs=6))
        outs.append(out)
    assert outs[0].exists() and outs[0].read_bytes() == outs[1].read_bytes(), reports[0]["per_window_error"]
    assert all(r["criterion"]["met"] and r["method"] == "recipe" for r in reports)
    assert reports[0]["activation_type"] == INT8_RECIPE["activation_type"] and reports[0]["quantized_nodes"] > 5
    never = tmp_path / "never.onnx"
    missed = quantize_int8_recipe(pre, never, windows, ate_fn=lambda p: 1.0 if p == source else 1.2,
                                  workdir=tmp_path / "w-never", reference_path=source, metadata={},
                                  tolerance_pct=5.0, latency_runs=6)
    assert missed["criterion"]["met"] is False and not never.exists()
    assert missed["ate_change_pct"] == pytest.approx(20.0)
