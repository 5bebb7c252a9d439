"""Renderings of a VerifyReport (`results.VerifyReport`, taken as it is: this module imports nothing of verify):
the terminal table, JUnit XML (xml.etree) and Markdown."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from typing import Any

from ..console import table

_BUDGET_LABELS = {"params": "params", "flops": "FLOPs (thop)", "peak_memory_mb": "peak memory (MB)"}
EDGE_NOTE = ("Edge cases (zeros, accel ±16 g, gyro ±2000 deg/s, step changes) are judged by |dv| <= tol·(1+|v_ref|), "
             "since outputs there can be large; int8 edge cases are reported, not judged.")


def _size(n: int | None) -> str:
    if n is None:
        return "-"
    return f"{n / 2**20:.2f} MB" if n >= 2**20 else f"{n / 1024:.1f} kB"


def _g(value: Any, digits: int = 2) -> str:
    return f"{value:.{digits}e}" if isinstance(value, (int, float)) else "-"


def _budget_value(metric: str, value: float) -> str:
    return f"{value:,.3f}" if metric == "peak_memory_mb" else f"{int(value):,}"


def _verdict(art: Any) -> str:
    if art.status == "skipped":
        return "skipped"
    if art.passed:
        return f"pass; not run: {', '.join(art.not_run)}" if art.not_run else "pass"
    return "FAIL: " + ", ".join(c.name for c in art.checks if c.status == "failed")


def artifact_rows(report: Any) -> list[list[str]]:
    """Rows: artifact, format, precision, size, max |dv| vs fp32, tolerance, vs fp64, ATE, ΔATE, verdict."""
    ref_mean = report.reference.get("trajectory", {}).get("mean", {})
    rows = [["reference", "torch", "fp32", "-", "-", "-", _g(report.reference["fp32_vs_fp64_real"]["max_abs"]),
             f"{ref_mean['ate']:.4f}" if "ate" in ref_mean else "-", "-", ""]]
    for art in report.artifacts:
        t, tr = art.check("tensors"), art.check("trajectories")
        td = t.details if t is not None else {}
        trd = tr.details if tr is not None else {}
        ate = trd.get("mean", {}).get("ate")
        change = trd.get("ate_change_pct")
        rows.append([
            art.name, art.format, art.precision, _size(art.size_bytes),
            _g(td.get("real_vs_fp32", {}).get("max_abs")), _g(td.get("tolerance_max_abs"), 1),
            _g(td.get("real_vs_fp64", {}).get("max_abs")), f"{ate:.4f}" if isinstance(ate, float) else "-",
            f"{round(change, 3) + 0.0:+.3f} %" if isinstance(change, float) else "-", _verdict(art),
        ])
    return rows


_HEAD = ["artifact", "format", "precision", "size", "max |dv|", "tol", "vs fp64", "ATE (m)", "ΔATE", "verdict"]


def budget_rows(report: Any) -> list[list[str]]:
    if report.budget is None:
        return []
    return [[_BUDGET_LABELS.get(m, m), _budget_value(m, c["value"]), _budget_value(m, c["limit"]), f"{c['ratio']:.3f}",
             "ok" if c["ok"] else "OVER"] for m, c in report.budget.checks.items()]


def _header_lines(report: Any) -> list[str]:
    ck, m, inp = report.checkpoint, report.manifest, report.inputs
    traj = inp.get("trajectory_sequences", [])
    return [
        f"checkpoint {ck['path']} (sha256 {str(ck['sha256'])[:12]}…, {ck['form']} form) vs "
        f"{report.artifact_dir}/manifest.json (exported {m.get('created_utc', '?')}, "
        f"tinyio-export {m.get('tinyio_export_version', '?')})",
        f"checkpoint: {report.source.message}",
        f"tensors: {inp['windows']} real windows from {inp['data']} + {len(inp.get('edge_cases', []))} edge cases; "
        f"max |dv| in m/s vs the float32 reference, 'vs fp64' vs the float64 reference",
        f"trajectories: {inp.get('trajectory_seconds', 0):.0f} s of {len(traj)} sequences "
        f"(int8 files: {inp.get('int8_trajectory_seconds', inp.get('trajectory_seconds', 0)):.0f} s), RoNIN "
        "reconstruction; ΔATE = change of the mean ATE vs the reference",
    ] + _fresh_lines(inp)


def _fresh_lines(inp: Any) -> list[str]:
    """What was drawn and exported afresh for this run (the seed reproduces the drawn windows)."""
    lines = []
    fresh = inp.get("fresh")
    if fresh:
        lines.append(f"batches: {fresh['real_windows']} real windows at random starts + {fresh['still_windows']} "
                     f"still-phone windows + {fresh['edge_cases']} edge cases drawn for this run (seed "
                     f"{fresh['seed']}), fed at batch {', '.join(map(str, fresh['batches']))}")
    afresh = inp.get("exported_afresh")
    if afresh is not None:
        lines.append("structure: each artifact against what the checkpoint exports to; exported afresh here: "
                     + (", ".join(afresh) if afresh else "none (this process had exported them)"))
    return lines


def terminal(report: Any) -> str:
    lines = _header_lines(report) + ["", table(_HEAD, artifact_rows(report), align="llllrrrrrl")]
    lines += ["", EDGE_NOTE]
    if report.budget is not None:
        lines += ["", f"budget of the deploy model ({report.budget.budget_file})", "",
                  table(["metric", "value", "limit", "ratio", "verdict"], budget_rows(report))]
    failures, not_run = report.failures(), report.not_run()
    lines.append("")
    lines += [f"WARNING: {w}" for w in report.warnings()]
    if not_run:
        lines.append(f"NOT RUN ({len(not_run)} check{'s' if len(not_run) != 1 else ''}, not counted as passed):")
        lines += [f"  - {line}" for line in not_run]
    if failures:
        lines.append(f"FAILED ({len(failures)} check{'s' if len(failures) != 1 else ''}):")
        lines += [f"  - {f}" for f in failures]
    elif not_run:
        lines.append(f"PASSED: every check that ran; {len(not_run)} not run (listed above) ({report.seconds:.1f} s)")
    else:
        lines.append(f"PASSED: every check ({report.seconds:.1f} s)")
    return "\n".join(lines)


def markdown(report: Any) -> str:
    def md_table(head: list[str], rows: list[list[str]]) -> list[str]:
        esc = lambda s: str(s).replace("|", "\\|")  # noqa: E731
        return ["| " + " | ".join(esc(h) for h in head) + " |", "|" + "---|" * len(head)] + [
            "| " + " | ".join(esc(c) for c in row) + " |" for row in rows]

    verdict = "✅ passed" if report.passed else "❌ failed"
    out = [f"# tinyio-export verify: {verdict}", ""]
    out += [f"- {line}" for line in _header_lines(report)] + [""]
    out += ["## Artifacts", ""] + md_table(_HEAD, artifact_rows(report)) + ["", EDGE_NOTE, ""]
    if report.budget is not None:
        out += ["## Budget of the deploy model", "", f"`{report.budget.budget_file}`", ""]
        out += md_table(["metric", "value", "limit", "ratio", "verdict"], budget_rows(report)) + [""]
    failures = report.failures()
    if report.warnings():
        out += ["## Warnings", ""] + [f"- {w}" for w in report.warnings()] + [""]
    if failures:
        out += ["## Failures", ""] + [f"- `{f.split(':', 1)[0]}`:{f.split(':', 1)[1]}" for f in failures] + [""]
    if report.not_run():
        out += ["## Not run (not counted as passed)", ""] + [
            f"- `{line.split(':', 1)[0]}`:{line.split(':', 1)[1]}" for line in report.not_run()] + [""]
    out += ["## Per check", ""]
    for art in report.artifacts:
        for c in art.checks:
            out.append(f"- **{art.name} / {c.name}** ({c.status}): {c.message}")
    out.append("")
    return "\n".join(out)


def junit_xml(report: Any) -> str:
    """One testsuite; testcases: the checkpoint match, every artifact's checks, every budget metric."""
    cases: list[tuple[str, str, str, str, float, str]] = []  # classname, name, status, message, seconds, text
    cases.append(("verify.checkpoint", "source checkpoint", report.source.status, report.source.message,
                  report.source.seconds, json.dumps(report.source.details, indent=1, default=str)))
    for art in report.artifacts:
        for c in art.checks:
            summary = {k: v for k, v in c.details.items() if k not in ("edge_cases", "sequences")}
            cases.append((f"verify.{art.name}", c.name, c.status, c.message, c.seconds,
                          json.dumps(summary, indent=1, default=str)))
    if report.budget is not None:
        for metric, c in report.budget.checks.items():
            value, limit = _budget_value(metric, c["value"]), _budget_value(metric, c["limit"])
            msg = f"{value} vs limit {limit} (ratio {c['ratio']:.3f})"
            cases.append(("verify.budget", metric, "passed" if c["ok"] else "failed",
                          ("over budget: " if not c["ok"] else "") + msg, 0.0, report.budget.budget_file))
    failures = sum(1 for c in cases if c[2] == "failed")
    skipped = sum(1 for c in cases if c[2] == "skipped")
    attrs = {"name": "tinyio-export verify", "tests": str(len(cases)), "failures": str(failures), "errors": "0",
             "skipped": str(skipped), "time": f"{report.seconds:.3f}"}
    root = ET.Element("testsuites", attrs)
    suite = ET.SubElement(root, "testsuite", attrs)
    props = ET.SubElement(suite, "properties")
    for key, value in (("checkpoint", report.checkpoint["path"]), ("checkpoint_sha256", report.checkpoint["sha256"]),
                       ("artifact_dir", report.artifact_dir), ("data", report.inputs.get("data", ""))):
        ET.SubElement(props, "property", {"name": key, "value": str(value)})
    for classname, name, status, message, seconds, text in cases:
        case = ET.SubElement(suite, "testcase", {"classname": classname, "name": name, "time": f"{seconds:.3f}"})
        if status == "failed":
            failure = ET.SubElement(case, "failure", {"message": message, "type": "VerificationFailure"})
            failure.text = f"{message}\n\n{text}"
        elif status == "skipped":
            ET.SubElement(case, "skipped", {"message": message})
        else:
            ET.SubElement(case, "system-out").text = message
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
