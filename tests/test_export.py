"""`export`: every format from one small random-weight checkpoint, exported once per test session.

With random weights the ATE criterion is meaningless: int8 runs with a fake `ate_fn` here (the real
criterion is tested as a mechanism in test_quantize.py).
"""
import atexit
import dataclasses
import functools
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, load_checkpoint, save_checkpoint
from tinyio_export.cli import main
from tinyio_export.export import ExportInputError, exit_code, export_artifacts, load_runner
from tinyio_export.export.formats import FORMATS as ARTIFACTS  # every format the exporter writes
from tinyio_export.export.formats import artifact_path, slot
from tinyio_export.export.manifest import load_reference
from tinyio_export.export.torchscript import read_extra_metadata
from tinyio_export.nets import config_to_dict
from tinyio_export.onnx_file import METADATA_KEYS
from tinyio_export.util import runners as runners_mod
from tinyio_export.util.errors import ToolMissing
from tinyio_export.util.runners import cannot_run_here
from tinyio_export.verify import read_manifest

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(2, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)
ONNX_FILES = ("onnx", "mobile", "int8", "fp16")


def fake_ate(path):
    return 1.0


@functools.lru_cache(maxsize=None)
def small_export():
    """(root, checkpoint path, data dir, out dir, manifest) of one full export; shared by the export test modules."""
    from tinyio_export.data.simulate import simulate_dataset

    root = Path(tempfile.mkdtemp(prefix="tinyio-export-test-"))
    atexit.register(shutil.rmtree, root, True)
    torch.manual_seed(0)  # one set of weights every session, so a failure can be reproduced
    ckpt = save_checkpoint(root / "small.pt", randomize_batchnorm(TinyIO(SMALL), seed=3).eval())
    data = root / "data"
    simulate_dataset(data, sequences=2, minutes=1, seed=0)
    out = root / "out"
    manifest = export_artifacts(ckpt, out, calib_dir=data, ate_fn=fake_ate, progress=False, latency_runs=30)
    return root, ckpt, data, out, manifest


@functools.lru_cache(maxsize=None)
def planar_int8_unexcluded() -> Path:
    """The small export's int8 source form (`export.cpu_form`, pre-processed) quantized as the search's first
    candidate (QUInt8 MinMax), with no node excluded: the structure the form gives int8. (The exported file itself
    may keep some nodes float: random weights quantize worse than trained ones, and the search judges the
    per-window error for real.)"""
    from tinyio_export.export.int8 import INT8_SOURCE_KEY
    from tinyio_export.quantize import calibration_windows, quantize_qdq
    from tinyio_export.verify.recompute import FreshExport
    from tinyio_runtime.ronin import load_sequences

    root, ckpt, data, out, _ = small_export()
    x, y = load_reference(out)
    made = FreshExport(load_checkpoint(ckpt), x, y)
    pre = made.source(INT8_SOURCE_KEY)
    windows = calibration_windows(load_sequences(data), SMALL.window, 20, 64)
    path = quantize_qdq(pre, root / "planar-unexcluded.int8.onnx", windows, activation_type="QUInt8",
                        method="MinMax")
    made.close()
    return path


@functools.lru_cache(maxsize=None)
def small_rresnet_export():
    """(root, checkpoint path, out dir, manifest) of one export of a small random-weight R-ResNet (every format)."""
    from tinyio_export import RResNet, RResNetConfig

    root = Path(tempfile.mkdtemp(prefix="tinyio-export-rresnet-test-"))
    atexit.register(shutil.rmtree, root, True)
    torch.manual_seed(0)  # one set of weights every session, so a failure can be reproduced
    model = RResNet(RResNetConfig(base_width=8, group_sizes=(1, 1), head_transition=4, head_fc=8))
    ckpt = save_checkpoint(root / "rresnet.pt", randomize_batchnorm(model, seed=1).eval())
    out = root / "out"
    manifest = export_artifacts(ckpt, out, ate_fn=fake_ate, progress=False, latency_runs=10)
    return root, ckpt, out, manifest


@pytest.fixture(scope="module")
def exported():
    return small_export()


def _entry(manifest, name):
    return next(a for a in manifest["artifacts"] if a["name"] == name)


def test_every_format_is_written_and_listed(exported):
    root, ckpt, data, out, manifest = exported
    names = [a["name"] for a in manifest["artifacts"]]
    expected = ["onnx", "ort", "torchscript", "lite", "mobile", "int8", "fp16"]
    skipped = {s["name"]: s for s in manifest["skipped"]}
    for optional, rows, says in (("executorch", ["executorch"], "executorch is not installed"),
                                 ("litert", ["litert", "litert-int8"], "ai-edge-litert are not installed"),
                                 ("coreml", ["coreml", "coreml-fp16"], "coremltools is not installed")):
        try:
            ARTIFACTS[optional].tool()
            expected += rows  # installed: written and checked like the others
        except ToolMissing:
            for row in rows:
                entry = skipped.pop(row)
                assert entry["requested_explicitly"] is False and says in entry["reason"]
    assert skipped == {}
    assert names == expected, manifest["failed"]
    assert manifest["failed"] == [] and exit_code(manifest) == 0
    assert read_manifest(out) == json.loads(json.dumps(manifest))
    assert manifest["schema"] == 1 and manifest["source_checkpoint"]["sha256"] == load_checkpoint(ckpt).sha256
    assert manifest["source_checkpoint"]["form"] == "train" and manifest["source_checkpoint"][
        "config"
    ] == config_to_dict(SMALL)
    assert manifest["reference_inputs"]["count"] == 64 and manifest["reference_inputs"]["data_windows"] == 32
    from tinyio_export.util.files import artifact_sha256, artifact_size, file_sha256

    for a in manifest["artifacts"]:
        path = out / a["path"]
        if a["format"] == "mlpackage":  # a directory: one hash over its files
            assert path.is_dir() and a["sha256"] == artifact_sha256(path) and a["size_bytes"] == artifact_size(path)
        else:
            assert path.is_file() and a["sha256"] == file_sha256(path) and a["size_bytes"] == path.stat().st_size
        for key in ("format", "runtime", "runtime_version", "precision", "batch", "tolerance", "export_check"):
            assert key in a, (a["name"], key)
        assert {k: a[k] for k in ("path", "format", "runtime", "precision", "batch")} == slot(a["name"], "tinyio")
        assert a["export_check"]["passed"] is True
        if a["format"] in ("onnx", "ort"):
            assert a["opset"] == 18
    assert (out / "tinyio.required_operators.config").is_file() and (out / "reference_inputs.npz").is_file()
    leftovers = [p.name for p in out.iterdir() if p.name.startswith(".") or p.suffix == ".tmp"]
    assert leftovers == [] and not list(root.glob(".out.*"))


def test_file_names_follow_the_architecture():
    from tinyio_export.export.formats import STEMS, arch_named_by, artifact_stem, operator_config_path
    from tinyio_export.nets import ARCHS

    assert set(STEMS) == set(ARCHS)  # every architecture the exporter can load has its own file names
    names = {name: artifact_path(name, "tinyio") for name in ARTIFACTS}
    assert names == {"onnx": "tinyio.onnx", "ort": "tinyio.ort", "torchscript": "tinyio.pt", "lite": "tinyio.ptl",
                     "mobile": "tinyio.mobile.onnx", "int8": "tinyio.int8.onnx", "fp16": "tinyio.fp16.onnx",
                     "executorch": "tinyio.pte", "litert": "tinyio.tflite", "litert-int8": "tinyio.int8.tflite",
                     "coreml": "tinyio.mlpackage", "coreml-fp16": "tinyio.fp16.mlpackage"}
    assert {name: artifact_path(name, "r-resnet") for name in ARTIFACTS} == {
        name: "rresnet" + path[len("tinyio"):] for name, path in names.items()}
    assert operator_config_path("tinyio") == "tinyio.required_operators.config"
    assert operator_config_path("r-resnet") == "rresnet.required_operators.config"
    assert slot("int8", "r-resnet") == {"path": "rresnet.int8.onnx", "format": "onnx", "runtime": "onnxruntime",
                                        "precision": "int8", "batch": "dynamic"}
    assert [arch_named_by(p) for p in ("tinyio.onnx", "sub/rresnet.int8.onnx", "model.onnx")] == [
        "tinyio", "r-resnet", None]
    with pytest.raises(ValueError, match="no artifact names for architecture 'ronin'"):
        artifact_stem("ronin")


def test_an_rresnet_export_writes_rresnet_files_only():
    root, ckpt, out, manifest = small_rresnet_export()
    assert manifest["failed"] == [] and exit_code(manifest) == 0
    assert manifest["source_checkpoint"]["arch"] == "r-resnet"
    names = [a["name"] for a in manifest["artifacts"]]
    assert names[:7] == ["onnx", "ort", "torchscript", "lite", "mobile", "int8", "fp16"]
    for a in manifest["artifacts"]:
        assert {k: a[k] for k in ("path", "format", "runtime", "precision", "batch")} == slot(a["name"], "r-resnet")
    written = sorted(p.name for p in out.iterdir())
    assert not [n for n in written if n.startswith("tinyio")], written
    models = {n for n in written if n not in ("manifest.json", "reference_inputs.npz", "conformance")}
    assert models == {a["path"] for a in manifest["artifacts"]} | {"rresnet.required_operators.config"}
    kit = set(manifest["conformance"]["files"])  # the conformance kit, run from rresnet.onnx and its kin
    assert {f["path"] for f in manifest["files"]} == {"reference_inputs.npz", "rresnet.required_operators.config"} | kit
    assert manifest["conformance"]["precisions"] == ["fp32", "fp16", "int8"]
    assert _entry(manifest, "ort")["required_operators_config"] == "rresnet.required_operators.config"
    assert "# - rresnet.ort" in (out / "rresnet.required_operators.config").read_text()


def test_numeric_checks_and_tolerances(exported):
    *_, manifest = exported
    for a in manifest["artifacts"]:
        check = a["export_check"]
        if cannot_run_here(a["runtime"]):  # a Core ML package off macOS: its prediction is named as not run
            assert check["prediction"]["status"] == "skipped" and "max_abs_diff" not in check
            assert a["tolerance"] == {"max_abs": 1e-4 if a["precision"] == "fp32" else 2e-2}
            continue
        if a["precision"] == "fp32":
            assert a["tolerance"] == {"max_abs": 1e-4} and check["max_abs_diff"] <= 1e-4
        elif a["precision"] == "fp16":
            assert a["tolerance"] == {"max_abs": 2e-2} and check["max_abs_diff"] <= 2e-2
    int8 = _entry(manifest, "int8")
    measured = max(int8["export_check"]["max_abs_diff"], int8["export_check"]["data_max_abs_diff"])
    # 1.5 x the measured error, capped at the project's rule (a looser tolerance would only be ignored by verify)
    assert 0 < int8["tolerance"]["max_abs"] <= 1.5 * measured * 1.01
    assert int8["tolerance"]["ate_change_pct"] == 5.0
    q = int8["quantization"]
    assert q["format"] == "QDQ" and q["per_channel"] and q["weight_type"] == "QInt8"
    assert set(q["latency_ms"]) == {"fp32", "QUInt8"} and q["activation_type"] == "QUInt8"
    assert [m["method"] for m in q["methods"]] == ["MinMax", "Entropy", "Percentile"]
    # random weights: the ATE is faked, the per-window error is real, so some nodes may be kept in float
    assert q["criterion"] == {"ate_change_pct_max": 5.0, "two_sided": True, "tensor_ceiling_fraction": 0.8,
                              "met": True}
    assert len(q["excluded_nodes"]) == (q["exclusion_steps"][-1]["excluded"] if q["exclusion_steps"] else 0)
    assert 0 < len(q["per_layer_errors"]) <= 10


def test_onnx_contract_and_metadata(exported):
    _, ckpt, _, out, manifest = exported
    sha = load_checkpoint(ckpt).sha256
    for name in ONNX_FILES:
        model = onnx.load(str(out / artifact_path(name, "tinyio")))
        onnx.checker.check_model(model, full_check=True)
        assert [(o.domain, o.version) for o in model.opset_import if o.domain in ("", "ai.onnx")] == [("", 18)]
        inp, outp = model.graph.input[0], model.graph.output[0]
        dims = [d.dim_value or d.dim_param for d in inp.type.tensor_type.shape.dim]
        assert (
            inp.name == "imu" and outp.name == "velocity" and inp.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
        )
        assert dims == ([1, 6, 200] if name == "mobile" else ["batch", 6, 200])
        meta = {p.key: p.value for p in model.metadata_props}
        assert set(METADATA_KEYS) <= set(meta), name
        assert meta["tinyio.window"] == "200" and meta["tinyio.step"] == "10" and meta["tinyio.sample_rate_hz"] == "200"
        assert meta["tinyio.channels"] == "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z"
        assert meta["tinyio.frame"] == "gravity_aligned_game_rv" and meta["tinyio.arch"] == "tinyio"
        assert meta["tinyio.precision"] == ARTIFACTS[name].precision and meta["tinyio.source_sha256"] == sha
        assert json.loads(meta["tinyio.config"]) == config_to_dict(SMALL)
        assert set(json.loads(meta["tinyio.units"])) == {"gyro", "accel", "velocity"}
    ort_meta = ort.InferenceSession(str(out / "tinyio.ort"), providers=["CPUExecutionProvider"]).get_modelmeta()
    assert set(METADATA_KEYS) <= set(ort_meta.custom_metadata_map)
    assert read_extra_metadata(out / "tinyio.pt")["tinyio.source_sha256"] == sha


def test_the_runtime_reads_the_files(exported):
    from tinyio_runtime.model import load_session, read_model_info

    out = exported[3]
    for name, batch in (("onnx", None), ("mobile", 1), ("int8", None), ("fp16", None)):
        info = read_model_info(load_session(out / artifact_path(name, "tinyio")))
        assert (info.window, info.step, info.sample_rate_hz, info.batch) == (200, 10, 200.0, batch)


def test_runners_reproduce_the_reference_outputs(exported):
    *_, out, manifest = exported
    x, y = load_reference(out)
    for a in manifest["artifacts"]:
        if cannot_run_here(a["runtime"]):  # Core ML off macOS: a clear error, no numbers
            with pytest.raises(RuntimeError, match="needs macOS"):
                load_runner(a, out)
            continue
        got = load_runner(a, out)(x)
        assert got.shape == (64, 2) and got.dtype == np.float32
        assert np.abs(got - y).max() <= a["tolerance"]["max_abs"], a["name"]
    mobile = load_runner(_entry(manifest, "mobile"), out)  # fixed batch 1: chunked
    assert np.allclose(mobile(x[:3]), y[:3], atol=1e-4)
    assert load_runner(_entry(manifest, "onnx"), out)(x[:0]).shape == (0, 2)


def test_mobile_graph_is_2d_and_the_verdicts_are_recorded(exported):
    *_, out, manifest = exported
    model = onnx.load(str(out / "tinyio.mobile.onnx"))
    inits = {i.name: i for i in model.graph.initializer}
    ops = {n.op_type for n in model.graph.node}
    assert "ReduceMax" not in ops and "Unsqueeze" not in ops
    for node in model.graph.node:
        if node.op_type == "Conv":
            assert len(inits[node.input[1]].dims) == 4
        if node.op_type in ("MaxPool", "AveragePool"):
            assert len([a for a in node.attribute if a.name == "kernel_shape"][0].ints) == 2
    usability = _entry(manifest, "mobile")["mobile_usability"]
    for ep in ("nnapi", "coreml_mlprogram"):
        assert usability[ep]["verdict"] == "YES" and usability[ep]["all_nodes_supported"], usability[ep]
        assert usability[ep]["partitions"] == 1 and usability[ep]["unsupported_ops"] == []
    assert any("nnapi" in line for line in usability["log"])


def test_ort_file_and_its_operator_config(exported):
    *_, out, manifest = exported
    entry = _entry(manifest, "ort")
    assert entry["required_operators_config"] == "tinyio.required_operators.config"
    text = (out / "tinyio.required_operators.config").read_text()
    assert "ai.onnx;" in text and "Conv" in text and "/tmp" not in text and str(out) not in text


def test_existing_folder_is_refused_then_replaced_with_force(exported, tmp_path):
    ckpt = exported[1]
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not empty"):
        export_artifacts(ckpt, out, formats=["torchscript"], progress=False)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    manifest = export_artifacts(ckpt, out, formats=["torchscript"], progress=False, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "reference_inputs.npz", "tinyio.pt"]
    assert [a["name"] for a in manifest["artifacts"]] == ["torchscript"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging or old folder left


def test_an_interrupted_export_leaves_nothing_that_looks_finished(exported, tmp_path, monkeypatch):
    from tinyio_export.export import torchscript

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(torchscript, "export_lite", boom)
    with pytest.raises(KeyboardInterrupt):
        export_artifacts(exported[1], tmp_path / "out", formats=["torchscript", "lite"], progress=False)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_check_is_listed_and_the_others_stay(exported, tmp_path, monkeypatch):
    good = runners_mod._RUNTIMES["torch.lite"]

    def broken(path, batch):
        run = good(path, batch)
        return lambda x: run(x) + 1e-3

    monkeypatch.setitem(runners_mod._RUNTIMES, "torch.lite", broken)
    manifest = export_artifacts(exported[1], tmp_path / "out", formats="torchscript,lite", progress=False)
    assert [a["name"] for a in manifest["artifacts"]] == ["torchscript"]
    assert manifest["failed"][0]["name"] == "lite" and manifest["failed"][0]["kind"] == "check"
    assert "exceeds the fp32 tolerance" in manifest["failed"][0]["error"]
    assert not (tmp_path / "out" / "tinyio.ptl").exists() and exit_code(manifest) == 1


def test_executorch_requested_without_the_package_is_skipped_with_exit_2(exported, tmp_path):
    try:
        import executorch  # noqa: F401
        pytest.skip("executorch is installed (this checks the skip without it: run it in a venv without the "
                    "`executorch` extra)")
    except ImportError:
        pass
    manifest = export_artifacts(exported[1], tmp_path / "out", formats=["executorch"], progress=False)
    assert manifest["artifacts"] == [] and manifest["skipped"][0]["requested_explicitly"] is True
    assert exit_code(manifest) == 2


def test_bad_inputs(exported, tmp_path):
    ckpt = exported[1]
    with pytest.raises(ExportInputError, match="unknown format"):
        export_artifacts(ckpt, tmp_path / "a", formats=["onnx", "tflite"], progress=False)
    with pytest.raises(ExportInputError, match="calibration data"):
        export_artifacts(ckpt, tmp_path / "b", formats=["int8"], calib_dir=tmp_path / "missing", progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_cli(exported, tmp_path, capsys):
    ckpt = exported[1]
    assert (
        main(["export", str(ckpt), "--out", str(tmp_path / "o"), "--formats", "torchscript", "--quiet", "--json"]) == 0
    )
    printed = json.loads(capsys.readouterr().out)
    assert printed["artifacts"][0]["name"] == "torchscript"
    assert main(["export", str(ckpt), "--out", str(tmp_path / "o"), "--formats", "torchscript", "--quiet"]) == 2
    assert "not empty" in capsys.readouterr().err
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    assert main(["export", str(tmp_path / "bad.pt"), "--out", str(tmp_path / "p"), "--quiet"]) == 2
    assert main(["export", str(ckpt), "--out", str(tmp_path / "q"), "--formats", "int8", "--calib",
                 str(tmp_path / "nothing"), "--quiet"]) == 2
    assert main(["export", str(ckpt), "--out", str(tmp_path / "r"), "--formats", "lite", "--quiet"]) == 0
    assert "lite" in capsys.readouterr().out


def test_summary_text(exported):
    from tinyio_export.cli.export import summary as _summary

    text = _summary(exported[4])
    assert "tinyio.mobile.onnx" in text and "nnapi YES" in text and "int8:" in text


@pytest.mark.parametrize("arch", ["tinyio-no-dpaa", "r-resnet"])
def test_the_2d_rewrite_keeps_the_numbers_of_other_layouts(arch):
    from tinyio_export import RResNet, RResNetConfig, reparameterize
    from tinyio_export.export.mobile import to_mobile

    if arch == "r-resnet":
        model = RResNet(RResNetConfig(base_width=8, group_sizes=(1, 1), head_transition=4, head_fc=8))
    else:
        model = TinyIO(dataclasses.replace(SMALL, use_dpaa=False, identity_bn=True))
    deploy = reparameterize(randomize_batchnorm(model).eval())
    x = torch.randn(3, 6, 200, generator=torch.Generator().manual_seed(0))
    mobile = to_mobile(deploy)
    assert not any(isinstance(m, (torch.nn.Conv1d, torch.nn.MaxPool1d)) for m in mobile.modules())
    with torch.no_grad():
        assert torch.allclose(mobile(x), deploy(x), atol=1e-5)


@pytest.mark.parametrize("planar_attention", [False, True], ids=["dpaa-1d", "dpaa-planar"])
@pytest.mark.parametrize("layout", ["tinyio-train", "tinyio-deploy", "tinyio-no-dpaa-identity-bn", "r-resnet"])
def test_the_cpu_graph_form_keeps_the_numbers(layout, planar_attention):
    """Conv blocks as 2-D twins, DPAA streamlined (in 1-D or 2-D): same outputs (random BN statistics), no
    1-D conv left outside DPAA, and none at all when DPAA is planar too."""
    from tinyio_export import RResNet, RResNetConfig, reparameterize
    from tinyio_export.export.cpu_form import to_cpu_form
    from tinyio_export.forms import CPU, CPU_INT8
    from tinyio_export.nets.dpaa import DPAA, PlanarDPAA, StreamlinedDPAA
    from tinyio_export.nets.layers import PerSensorConv, Planar

    if layout == "r-resnet":
        model = RResNet(RResNetConfig(base_width=8, group_sizes=(1, 1), head_transition=4, head_fc=8))
    elif layout == "tinyio-no-dpaa-identity-bn":
        model = TinyIO(dataclasses.replace(SMALL, use_dpaa=False, identity_bn=True))
    else:
        model = TinyIO(SMALL)
    model = randomize_batchnorm(model).eval()
    for m in model.modules():  # alpha != beta, so a swapped fusion weight would show
        if isinstance(m, DPAA):
            with torch.no_grad():
                m.fusion_logits.copy_(torch.tensor([0.7, -0.4]))
    if layout != "tinyio-train":
        model = reparameterize(model)
    x = torch.randn(3, 6, 200, generator=torch.Generator().manual_seed(0)) * 2
    cpu = to_cpu_form(model, CPU_INT8 if planar_attention else CPU)
    assert any(isinstance(m, Planar) for m in cpu.modules())
    assert not any(isinstance(m, DPAA) for m in cpu.modules())
    dpaa_convs = {id(c) for m in cpu.modules() if isinstance(m, StreamlinedDPAA) for c in m.modules()}
    head_convs = {id(c) for c in cpu.modules() if isinstance(c, torch.nn.Linear)}
    assert not [m for m in cpu.modules() if isinstance(m, torch.nn.Conv1d) and id(m) not in dpaa_convs | head_convs]
    if planar_attention:
        assert not dpaa_convs and not any(isinstance(m, torch.nn.Conv1d) for m in cpu.modules())
        assert sum(isinstance(m, PerSensorConv) for m in cpu.modules()) == 1
        if layout in ("tinyio-train", "tinyio-deploy"):
            planar_dpaa = [m for m in cpu.modules() if isinstance(m, PlanarDPAA)]
            assert len(planar_dpaa) == sum(SMALL.stage_depths)
            # all the stages are one 2-D region: no squeeze / unsqueeze between blocks
            assert isinstance(cpu.stages, Planar) and not any(isinstance(m, Planar) for m in cpu.stages.block.modules())
    with torch.no_grad():
        ref, got = model(x), cpu(x)
    assert torch.allclose(got, ref, atol=1e-5 * (1 + float(ref.abs().max())))
    assert not any(p is q for p in model.parameters() for q in cpu.parameters())  # a copy: the input is untouched


def test_the_exported_onnx_runs_its_conv_blocks_as_2d(exported):
    out = exported[3]
    model = onnx.load(str(out / "tinyio.onnx"))
    ranks = {init.name: len(init.dims) for init in model.graph.initializer}
    conv_ranks = [ranks[n.input[1]] for n in model.graph.node if n.op_type == "Conv"]
    # RepBlock convs (and the head's transition) are Conv2d (4-D weights); DPAA's small convs stay 1-D
    assert conv_ranks.count(4) >= 1 + sum(SMALL.stage_depths) + 1 and set(conv_ranks) == {3, 4}
    # each DPAA: its shared MLP as two Gemms, its broadcast sum as one MatMul of two activations (no broadcast Add)
    consts = set(ranks)
    blocks = sum(SMALL.stage_depths)
    mixes = [n for n in model.graph.node if n.op_type == "MatMul" and not consts & set(n.input)]
    assert len(mixes) == blocks and conv_ranks.count(3) == blocks  # the 1-D convs left: DPAA's temporal conv
    assert sum(n.op_type == "Gemm" for n in model.graph.node) >= 2 * blocks
    broadcast_adds = [n for n in model.graph.node if n.op_type == "Add" and not consts & set(n.input)]
    assert not broadcast_adds, "DPAA's broadcast Add is back"
    report = _entry(read_manifest(out), "onnx")["onnx_export"]
    assert report["graph_form"] == "cpu" and report["graph_form_max_abs_diff"] < 1e-5


def test_per_sensor_conv_is_the_same_conv():
    from tinyio_export.nets.layers import PerSensorConv, split_input_conv

    torch.manual_seed(0)
    for conv, x in ((torch.nn.Conv1d(6, 5, 3, 2, 1), torch.randn(3, 6, 40)),
                    (torch.nn.Conv2d(6, 5, (1, 7), (1, 2), (0, 3)), torch.randn(3, 6, 1, 40))):
        split = PerSensorConv(conv)
        assert [p.in_channels for p in split.parts] == [3, 3] and split.parts[0].bias is None
        assert sum(p.weight.numel() for p in split.parts) == conv.weight.numel()
        with torch.no_grad():
            assert torch.allclose(split(x * 10), conv(x * 10), atol=1e-5)
    with pytest.raises(ValueError, match="tile"):
        PerSensorConv(torch.nn.Conv1d(8, 4, 3))
    with pytest.raises(ValueError, match="plain"):
        PerSensorConv(torch.nn.Conv1d(6, 6, 3, groups=2))
    with pytest.raises(ValueError, match="input channels"):
        split_input_conv(torch.nn.Sequential(torch.nn.Conv1d(4, 6, 1), torch.nn.Conv1d(6, 6, 1)), 6)


def _ort_optimized_ops(path, tmp_path):
    """Op types of the graph ONNX Runtime runs (CPU provider, all optimizations), as a Counter."""
    import collections

    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.optimized_model_filepath = str(tmp_path / "optimized.onnx")
    so.log_severity_level = 3
    ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    return collections.Counter(n.op_type for n in onnx.load(so.optimized_model_filepath).graph.node)


def test_int8_is_quantized_from_the_planar_form(exported, tmp_path):
    """The int8 file comes from the CPU form made for it: DPAA in 2-D with its channel means as 1x1 convs
    that are quantized, the stem as one conv per sensor behind float Slices (so it is quantized too);
    ONNX Runtime then keeps its NHWC int8 layout through DPAA (the 1-D form cost two Transposes per
    block) and pools in uint8 NHWC, DPAA's time pools too; the same bits at every batch size (what the
    reckoner's batching needs)."""
    *_, out, manifest = exported
    q = _entry(manifest, "int8")["quantization"]
    assert q["source_graph_form"] == "cpu-int8"
    path = planar_int8_unexcluded()
    nodes = onnx.load(str(path)).graph.node
    blocks = sum(SMALL.stage_depths)
    assert sum(n.op_type == "Conv" and n.name.startswith("channel_mean_conv_") for n in nodes) == blocks
    assert not any(n.op_type == "MatMul" for n in nodes)
    by_name = {n.name: n for n in nodes}
    assert len(q["always_float"]) == 2 and all(by_name[n].op_type == "Slice" for n in q["always_float"])
    ops = _ort_optimized_ops(path, tmp_path)
    # per LIOB: rep, fc1, fc2, channel mean, temporal; + the 2 stem convs, the end block and the head's transition
    assert ops["QLinearConv"] == 5 * blocks + 4, ops
    assert ops["Transpose"] <= 4 and ops["MaxPool"] == 0 and ops["Conv"] == 0, ops
    # the stem's pool and each DPAA's time pools run as uint8 NHWC pools, none as a float reduction
    assert ops["NhwcMaxPool"] == 1 + blocks and ops["QLinearAveragePool"] == blocks and ops["ReduceMean"] == 0, ops
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(5).normal(size=(7, 6, 200)).astype(np.float32) * 2
    together = session.run(None, {"imu": x})[0]
    alone = np.concatenate([session.run(None, {"imu": x[i:i + 1]})[0] for i in range(len(x))])
    assert np.array_equal(together, alone)
