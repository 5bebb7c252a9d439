"""The deploy report: the artifact and budget tables (terminal, Markdown, HTML) and its plots (PNG).

Pure rendering: everything comes in as the plain dict `pipeline.deploy` builds; nothing here runs a model.
The HTML references the PNGs beside it by relative path, so it opens offline.
"""
from __future__ import annotations

import html
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .console import footnotes, table
from .util.files import atomic_write
from .writes import atomic_write_text

ARTIFACT_HEADERS = ["format", "file", "size", "max |Δv| (m/s)", "ATE (m)", "RTE (m)", "PDE", "ΔATE",
                    "latency (ms)", "ms/window at 32", "real-time ×", "verdict"]
# What the artifact table's columns mean: printed under it on the terminal and in report.md / report.html.
ARTIFACT_TERMS = [
    "max |Δv|: the largest velocity difference from the training-form model on verify's windows; ΔATE: the "
    "change of the mean ATE against it. ATE / RTE / PDE: verify's offline RoNIN reconstruction of the held-out "
    "sequences (the first check seconds of each; an int8 file's rows on 4 x that, as far as it goes: its "
    "per-window error is noise, so its ΔATE is judged on more data, verify_rules.trajectory_seconds_for; its ATE "
    "is not comparable with the other rows', its ΔATE is).",
    "latency (ms): the one latency figure of this run per artifact: the median wall time of one call on one window "
    "(batch 1), one thread, each artifact in its own runtime, timed in interleaved rounds in deploy's latency step. "
    "Times printed by the export's precision searches only rank the candidates against each other.",
    "ms/window at 32: a call on 32 windows at once (what the streaming reckoner runs when it catches up), divided "
    "by 32.",
    "real-time ×: seconds of IMU data processed per second of compute: measured by streaming the held-out "
    "sequences through tinyio_runtime for ONNX Runtime artifacts, else the window step (0.05 s) / latency.",
]
BUDGET_HEADERS = ["model", "params", "paper", "ratio", "FLOPs (thop)", "paper", "ratio", "peak MB", "paper", "ratio"]


def _size(n: int | None) -> str:
    if n is None:
        return "-"
    return f"{n / 2**20:.2f} MB" if n >= 2**20 else f"{n / 1024:.0f} KB"


def _num(value: Any, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and not np.isfinite(value)) else format(value, fmt)


def _times(value: Any) -> str:
    """A real-time factor: whole numbers from 10 up, else 2 significant digits (0.36, not 0)."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value:.0f}" if value >= 10 else f"{value:.2g}"


def artifact_rows(report: Mapping[str, Any]) -> list[list[str]]:
    """One row per artifact (the trained model's own row first, as the reference)."""
    rows = []
    ref = report.get("reference") or {}
    if ref:
        rows.append(["train form (torch)", ref.get("path", "-"), _size(ref.get("size_bytes")), "reference",
                     _num(ref.get("ate"), ".3f"), _num(ref.get("rte"), ".3f"), _num(ref.get("pde"), ".4f"), "-",
                     _num(ref.get("latency_ms"), ".2f"), "-", _times(ref.get("realtime_factor")), "-"])
    for a in report.get("artifacts", []):
        delta = a.get("ate_change_pct")
        rows.append([
            a["name"], a.get("path", "-"), _size(a.get("size_bytes")), _num(a.get("max_abs_diff"), ".1e"),
            _num(a.get("ate"), ".3f"), _num(a.get("rte"), ".3f"), _num(a.get("pde"), ".4f"),
            "-" if delta is None else f"{delta:+.2f} %", _num(a.get("latency_ms"), ".2f"),
            _num(a.get("chunk_ms_per_window"), ".3f"), _times(a.get("realtime_factor")), a.get("verdict", "-"),
        ])
    return rows


def budget_rows(report: Mapping[str, Any]) -> list[list[str]]:
    """Our figures beside the paper's Table I, one row per model form."""
    rows = []
    for r in report.get("budget_table", []):
        ours, paper = r["ours"], r.get("paper") or {}
        row = [r["model"]]
        for metric, fmt in (("params", ",d"), ("flops", ",d"), ("peak_memory_mb", ".3f")):
            value, ref = ours.get(metric), paper.get(metric)
            row += [_num(value, fmt), _num(ref, fmt), f"{value / ref:.3f}" if value is not None and ref else "-"]
        rows.append(row)
    return rows


def pick_line(report: Mapping[str, Any]) -> str:
    """The fastest passing artifact of each precision, as one line ("" when none passed)."""
    picks = report.get("pick") or {}
    return ("fastest passing artifact per precision here (latency column): "
            + "; ".join(f"{p}: {name}" for p, name in picks.items())) if picks else ""


def format_terminal(report: Mapping[str, Any]) -> str:
    parts = [table(ARTIFACT_HEADERS, artifact_rows(report), align="ll" + "r" * 9 + "l")]
    if report.get("pick"):
        parts.append(pick_line(report))
    parts += [footnotes(ARTIFACT_TERMS), "", table(BUDGET_HEADERS, budget_rows(report))]
    if report.get("budget_notes"):
        parts.append(footnotes([report["budget_notes"]]))
    return "\n".join(parts)


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(h.replace("|", "\\|") for h in headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _html_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join(
        "<tr>"
        + "".join(f'<td class="{"bad" if c in ("FAIL", "fail") else ""}">{html.escape(str(c))}</td>' for c in row)
        + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


# ----------------------------------------------------------------------------------------------- plots
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def plot_trajectory(path: Path, title: str, ground_truth: np.ndarray, curves: Mapping[str, np.ndarray]) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(ground_truth[:, 0], ground_truth[:, 1], color="black", lw=2, label="ground truth")
    styles = ["-", "--", ":", "-."]
    for i, (label, xy) in enumerate(curves.items()):
        ax.plot(xy[:, 0], xy[:, 1], ls=styles[i % len(styles)], lw=1.3, label=label)
    ax.plot(*ground_truth[0], "o", color="black")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)
    return path


def plot_cdf(path: Path, metric: str, values: Mapping[str, Sequence[float]]) -> Path:
    """Cumulative distribution of a per-sequence metric for each model (the paper's Fig. 4 style)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for label, vals in values.items():
        v = np.sort(np.asarray(vals, dtype=float))
        if v.size:
            ax.step(np.concatenate([[0], v]), np.linspace(0, 1, v.size + 1), where="post", label=label)
    ax.set_xlabel(f"{metric} (m)")
    ax.set_ylabel("fraction of sequences")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"CDF of {metric} over held-out sequences")
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)
    return path


def plot_int8_layers(path: Path, layers: Sequence[Mapping[str, Any]], excluded: Sequence[str] = ()) -> Path:
    """Per-layer SQNR of the int8 model's activations (lower is worse); layers kept in float marked."""
    plt = _pyplot()
    names = [str(layer["node"]) for layer in layers]
    values = [float(layer["score_db"]) for layer in layers]
    fig, ax = plt.subplots(figsize=(7, 0.28 * max(len(names), 4) + 1.2))
    colors = ["tab:red" if n in set(excluded) else "tab:blue" for n in names]
    ax.barh(range(len(names)), values, color=colors)
    ax.set_yticks(range(len(names)), [n if len(n) < 48 else "…" + n[-46:] for n in names], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("SQNR (dB), int8 vs float activations; red: kept in float")
    ax.set_title("int8: per-layer quantization error (worst first)")
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)
    return path


def _save_figure(fig: Any, path: str | os.PathLike) -> None:
    """A PNG written atomically (a killed or failing save never leaves a half-written plot)."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))


# ---------------------------------------------------------------------------------------------- writing
_CSS = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;margin:1em 0}
td,th{border:1px solid #ccc;padding:4px 8px;text-align:right;font-size:13px}
td:first-child,th:first-child{text-align:left}
th{background:#f3f3f3}td.bad{color:#b00;font-weight:bold}img{max-width:560px;margin:6px;border:1px solid #eee}
.ok{color:#070}.fail{color:#b00}"""


def write_report(
    report: Mapping[str, Any], out_dir: str | os.PathLike, figures: Mapping[str, Sequence[str]]
) -> dict[str, str]:
    """Write report.md and report.html into out_dir; `figures` maps a section title to PNG file names."""
    out = Path(out_dir)
    verdict = "PASSED" if report.get("passed") else "FAILED"
    intro = report.get("summary", "")
    md = [f"# TinyIO deploy report: {verdict}", "", intro, "", "## Artifacts", "",
          _md_table(ARTIFACT_HEADERS, artifact_rows(report)), "", report.get("artifact_notes", ""), "",
          *[f"- {term}" for term in ARTIFACT_TERMS], "",
          "## Budget beside the paper's Table I", "", _md_table(BUDGET_HEADERS, budget_rows(report)), "",
          report.get("budget_notes", ""), ""]
    for title, files in figures.items():
        md += [f"## {title}", ""] + [f"![{f}]({f})" for f in files] + [""]
    if report.get("skipped"):
        md += ["## Skipped", ""] + [f"- {k['name']}: {k['reason']}" for k in report["skipped"]] + [""]
    if report.get("failures"):
        md += ["## Failures", ""] + [f"- {f}" for f in report["failures"]] + [""]
    md += [
        "## Steps",
        "",
        _md_table(["step", "seconds"], [[s["name"], f"{s['seconds']:.1f}"] for s in report.get("steps", [])]),
    ]
    md_text = "\n".join(md) + "\n"

    body = [f"<h1>TinyIO deploy report: <span class='{verdict.lower()}'>{verdict}</span></h1>",
            f"<p>{html.escape(intro)}</p>", "<h2>Artifacts</h2>", _html_table(ARTIFACT_HEADERS, artifact_rows(report)),
            f"<p>{html.escape(report.get('artifact_notes', ''))}</p>",
            "<ul>" + "".join(f"<li>{html.escape(term)}</li>" for term in ARTIFACT_TERMS) + "</ul>",
            "<h2>Budget beside the paper's Table I</h2>", _html_table(BUDGET_HEADERS, budget_rows(report)),
            f"<p>{html.escape(report.get('budget_notes', ''))}</p>"]
    for title, files in figures.items():
        body.append(f"<h2>{html.escape(title)}</h2><div>" + "".join(
            f'<img src="{html.escape(f)}" alt="{html.escape(f)}">' for f in files) + "</div>")
    if report.get("skipped"):
        body.append("<h2>Skipped</h2><ul>" + "".join(
            f"<li>{html.escape(k['name'])}: {html.escape(k['reason'])}</li>" for k in report["skipped"]) + "</ul>")
    if report.get("failures"):
        body.append(
            "<h2>Failures</h2><ul>" + "".join(f"<li>{html.escape(f)}</li>" for f in report["failures"]) + "</ul>"
        )
    body.append(
        "<h2>Steps</h2>"
        + _html_table(["step", "seconds"], [[s["name"], f"{s['seconds']:.1f}"] for s in report.get("steps", [])])
    )
    html_text = (f"<!doctype html><html><head><meta charset='utf-8'><title>TinyIO deploy report</title>"
                 f"<style>{_CSS}</style></head><body>{''.join(body)}</body></html>\n")

    atomic_write_text(out / "report.md", md_text)
    atomic_write_text(out / "report.html", html_text)
    return {"markdown": str(out / "report.md"), "html": str(out / "report.html")}
