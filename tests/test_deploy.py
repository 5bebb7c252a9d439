"""The deploy job end to end on a small model: artifacts, verification, replay, report, exit codes."""

import pytest
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, save_checkpoint
from tinyio_export.cli import main
from tinyio_export.data.simulate import simulate_dataset
from tinyio_export.report import artifact_rows, budget_rows

SMALL = TinyIOConfig(stem_width=8, stage_widths=(8, 16), stage_depths=(1, 2), stage_strides=(2, 2), end_width=16,
                     head_transition=8, head_fc=16, dpaa_reduction=4)


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    root = tmp_path_factory.mktemp("deploy")
    simulate_dataset(root / "heldout", sequences=2, minutes=0.5, seed=21)
    simulate_dataset(root / "calib", sequences=1, minutes=0.5, seed=22)
    ckpt = save_checkpoint(root / "small.pt", randomize_batchnorm(TinyIO(SMALL)).eval())
    out = root / "out"
    code = main(["deploy", str(ckpt), "--out", str(out), "--data", str(root / "heldout"), "--calib",
                 str(root / "calib"), "--formats", "onnx,int8", "--replay-seconds", "10", "--check-seconds", "20",
                 "--json"])
    return root, ckpt, out, code


def test_deploy_passes_and_writes_every_part_of_the_report(deployed, capsys):
    root, ckpt, out, code = deployed
    assert code == 0
    for name in ("tinyio.onnx", "tinyio.int8.onnx", "manifest.json", "report.html", "report.md",
                 "cdf_ate.png", "cdf_rte.png", "trajectory_seq_000.png", "trajectory_seq_001.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    html = (out / "report.html").read_text()
    assert "PASSED" in html and 'src="cdf_ate.png"' in html and "R-ResNet" in html
    assert "TinyIO_deploy" in (out / "report.md").read_text()


def test_deploy_report_rows_hold_measured_figures(deployed, tmp_path):
    root, ckpt, out, _ = deployed
    # Re-run quietly into another folder to get the report dict through the Python API.
    from tinyio_export.pipeline import deploy

    result = deploy(ckpt, tmp_path / "again", data=root / "heldout", calib=root / "calib", formats=["onnx"],
                    replay_seconds=10, check_seconds=20)
    (onnx,) = result["artifacts"]
    assert onnx["verdict"] == "pass" and onnx["max_abs_diff"] < 1e-4
    assert onnx["latency_ms"] > 0 and onnx["realtime_factor"] > 0 and onnx["realtime_measured"]
    assert abs(onnx["ate_change_pct"]) < 0.1
    assert onnx["streaming"]["sequences"] and onnx["streaming"]["mean"]["ate"] > 0
    assert [r["model"] for r in result["budget_table"]] == ["TinyIO (train form)", "TinyIO_deploy", "R-ResNet"]
    assert budget_rows(result)[2][1] == "4,634,882"  # R-ResNet params beside the paper's 4,635,000
    rows = artifact_rows(result)
    assert rows[0][3] == "reference" and rows[1][-1] == "pass"
    assert {s["name"] for s in result["steps"]} >= {"load checkpoint", "fuse and fold", "export + quantize", "verify",
                                                    "streaming replay", "latency", "report"}


def test_rerunning_into_the_same_folder_needs_force(deployed, capsys):
    root, ckpt, out, _ = deployed
    capsys.readouterr()
    assert main(["deploy", str(ckpt), "--out", str(out), "--data", str(root / "heldout")]) == 2
    assert "--force" in capsys.readouterr().err


def test_unusable_checkpoint_is_exit_2(tmp_path, capsys):
    (tmp_path / "bad.pt").write_text("nope")
    assert main(["deploy", str(tmp_path / "bad.pt"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_markdown_tables_keep_their_columns_and_skipped_formats_are_named(tmp_path):
    from tinyio_export.report import ARTIFACT_HEADERS, write_report

    report = {"passed": True, "artifacts": [{"name": "onnx", "path": "tinyio.onnx", "verdict": "pass"}],
              "skipped": [{"name": "executorch", "reason": "executorch is not installed"}]}
    write_report(report, tmp_path, {})
    md = (tmp_path / "report.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| format"))
    row = next(line for line in md.splitlines() if line.startswith("| onnx"))
    # a pipe inside a header ("max |Δv|") must not add columns
    assert header.replace("\\|", "").count("|") == row.replace("\\|", "").count("|") == len(ARTIFACT_HEADERS) + 1
    assert "executorch: executorch is not installed" in md
    assert "executorch is not installed" in (tmp_path / "report.html").read_text()


def test_an_rresnet_deploy_writes_and_reports_rresnet_files(deployed, capsys):
    """The deploy job on an R-ResNet checkpoint: its files are rresnet.*, verified, replayed and named in the report."""
    from tinyio_export import RResNet, RResNetConfig

    root = deployed[0]
    model = RResNet(RResNetConfig(base_width=8, group_sizes=(1, 1), head_transition=4, head_fc=8))
    ckpt = save_checkpoint(root / "rresnet.pt", randomize_batchnorm(model, seed=1).eval())
    out = root / "out-rresnet"
    code = main(["deploy", str(ckpt), "--out", str(out), "--data", str(root / "heldout"), "--calib",
                 str(root / "calib"), "--formats", "onnx,int8", "--replay-seconds", "10", "--check-seconds", "20",
                 "--json"])
    capsys.readouterr()
    assert code == 0
    files = sorted(p.name for p in out.iterdir())
    assert "rresnet.onnx" in files and "rresnet.int8.onnx" in files
    assert not [n for n in files if n.startswith("tinyio")], files
    markdown = (out / "report.md").read_text()
    assert "rresnet.onnx" in markdown and "rresnet.int8.onnx" in markdown and "tinyio.onnx" not in markdown


def test_the_terminal_tables_define_their_terms_and_name_each_pick_once():
    from tinyio_export.report import ARTIFACT_TERMS, format_terminal

    report = {"artifacts": [{"name": "fp16", "path": "tinyio.fp16.onnx", "precision": "fp16", "latency_ms": 2.5,
                             "chunk_ms_per_window": 0.4, "realtime_factor": 20.0, "verdict": "pass"}],
              "pick": {"fp16": "fp16 (onnxruntime, 2.50 ms)"}, "budget_notes": "FLOPs thop-style."}
    text = format_terminal(report)
    assert "fp16 fp16" not in text and "fp16: fp16 (onnxruntime, 2.50 ms)" in text
    flat = " ".join(text.split())
    for term in ARTIFACT_TERMS:  # every column that is not self-evident is defined under the table
        assert " ".join(term.split()) in flat
    assert flat.count("2.50") == 2  # the row and the pick: one latency figure for the artifact
    assert "FLOPs thop-style." in text
