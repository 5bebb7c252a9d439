"""Reading and judging an export folder's manifest: its schema, its files, the formats it must hold."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from ..export.formats import DEFAULT_REQUIRED, parse_formats
from ..export.manifest import MANIFEST_NAME
from ..util.files import file_sha256, within_artifact
from ..verify_rules import PRECISIONS, tolerance_problems
from .results import ArtifactResult, Check


class VerifyInputError(Exception):
    """Input that cannot be verified at all (missing/invalid manifest, no data): exit code 2."""


def read_manifest(artifact_dir: str | os.PathLike) -> dict[str, Any]:
    """The manifest of an export folder, validated (VerifyInputError naming the problem)."""
    directory = Path(artifact_dir)
    if not directory.is_dir():
        raise VerifyInputError(f"{directory}: no such artifact directory")
    path = directory / MANIFEST_NAME
    if not path.is_file():
        raise VerifyInputError(f"{path}: no manifest (is {directory} the output folder of `tinyio-export export`?)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VerifyInputError(f"{path}: not valid JSON ({exc})") from None
    problems = _manifest_problems(manifest, directory)
    if not problems:
        problems = _files_problems(manifest, directory)
    if problems:
        raise VerifyInputError(f"{path}: invalid manifest: {'; '.join(problems)}")
    return manifest


def _files_problems(m: Mapping[str, Any], directory: Path) -> list[str]:
    """The manifest's `files` (every other file the export wrote, hashed): a list of {path, sha256} inside."""
    files = m.get("files", [])
    if not isinstance(files, list):
        return ["files is not a list"]
    root, problems = directory.resolve(), []
    for i, item in enumerate(files):
        if not isinstance(item, dict) or not all(isinstance(item.get(k), str) and item[k] for k in ("path", "sha256")):
            problems.append(f"files[{i}] is not an object with path and sha256")
        elif root not in (root / item["path"]).resolve().parents:
            problems.append(f"files[{i}]: path {item['path']!r} leaves the artifact directory")
    return problems


def _manifest_problems(m: Any, directory: Path) -> list[str]:
    if not isinstance(m, dict):
        return ["not a JSON object"]
    problems = []
    if m.get("schema") != 1:
        problems.append(f"schema is {m.get('schema')!r}, expected 1")
    src = m.get("source_checkpoint")
    if not isinstance(src, dict) or not isinstance(src.get("sha256"), str):
        problems.append("source_checkpoint.sha256 missing")
    arts = m.get("artifacts")
    if not isinstance(arts, list):
        return problems + ["artifacts is not a list"]
    root = directory.resolve()
    for i, a in enumerate(arts):
        label = f"artifacts[{i}]"
        if not isinstance(a, dict):
            problems.append(f"{label} is not an object")
            continue
        label = f"artifact {a.get('name', i)!r}"
        for key in ("name", "format", "path", "runtime", "precision", "sha256"):
            if not isinstance(a.get(key), str) or not a.get(key):
                problems.append(f"{label}: {key} missing")
        if a.get("precision") not in (None, *PRECISIONS) and isinstance(a.get("precision"), str):
            problems.append(f"{label}: unknown precision {a['precision']!r}")
        if isinstance(a.get("path"), str) and root not in (root / a["path"]).resolve().parents:
            problems.append(f"{label}: path {a['path']!r} leaves the artifact directory")
        problems += [f"{label}: {p}" for p in tolerance_problems(a.get("tolerance"))]
    names = [a.get("name") for a in arts if isinstance(a, dict)]
    repeated = sorted({str(n) for n in names if names.count(n) > 1})
    if repeated:
        problems.append(f"artifacts lists {', '.join(repeated)} more than once (the exporter writes each format once)")
    for key in ("skipped", "failed"):
        if not isinstance(m.get(key, []), list):
            problems.append(f"{key} is not a list")
    return problems


# an unexpected file with one of these suffixes is a model (or builds a runtime) that no check has seen: a failure
MODEL_SUFFIXES = (".onnx", ".ort", ".pt", ".pth", ".ptl", ".pte", ".tflite", ".mlmodel", ".config")
PACKAGE_SUFFIXES = (".mlpackage", ".mlmodelc")  # a model that is a directory: every file inside is part of a model


def is_model_file(rel: str) -> bool:
    """Whether the relative path `rel` is a model file, or a file inside a model package directory."""
    parts = Path(rel).parts
    return Path(rel).suffix.lower() in MODEL_SUFFIXES or any(
        Path(p).suffix.lower() in PACKAGE_SUFFIXES for p in parts[:-1])


def unexported_result(item: Mapping[str, Any], status: str, message: str) -> ArtifactResult:
    """The result of a format the manifest lists as failed or skipped: no file to check, one `export` check."""
    return ArtifactResult(name=str(item.get("name")), format=str(item.get("format", "-")), precision="-", runtime="-",
                          path="-", size_bytes=None, checks=[Check("export", status, message)])


def required_formats(require: Iterable[str] | str | None, names: Iterable[str] | None = None) -> list[str]:
    """The formats a manifest must hold: `require` (names, a comma list, 'all', or 'none'), else `names`, else
    DEFAULT_REQUIRED. VerifyInputError for an unknown name."""

    if require is None:
        return list(names) if names is not None else list(DEFAULT_REQUIRED)
    if isinstance(require, str) and require.strip().lower() == "none":
        return []
    try:
        return parse_formats(require)
    except ValueError as exc:
        raise VerifyInputError(f"--require: {exc}") from None


def required_results(manifest: Mapping[str, Any], require: Sequence[str]) -> list[ArtifactResult]:
    """A failed `export` check for every required format the manifest lacks, and one for an empty manifest."""
    listed = {a["name"] for a in manifest["artifacts"]}
    failed = {str(f.get("name")) for f in manifest.get("failed", []) or [] if isinstance(f, Mapping)}
    skipped = {str(s.get("name")) for s in manifest.get("skipped", []) or [] if isinstance(s, Mapping)}
    out = []
    if not manifest["artifacts"]:
        out.append(("manifest", "the manifest lists no artifacts: nothing was verified"))
    for name in require:
        if name not in listed and name not in failed and name not in skipped:
            out.append((name, f"required format {name} is not in the manifest (deleted, or not exported; "
                              "--require names the formats this folder must hold)"))
    return [ArtifactResult(name=name, format="-", precision="-", runtime="-", path="-", size_bytes=None,
                           checks=[Check("export", "failed", message)]) for name, message in out]


def special_entries(directory: Path) -> list[str]:
    """Every symlink (to a file or a folder, inside a package too) and every entry that is neither a regular file
    nor a folder (a FIFO, a socket, a device) under `directory`, as 'path -> target' / 'path (a FIFO)'; walked
    without following links. A symlink's target can change after verify, or lie outside the folder, and an app
    or a CI job that copies the folder takes what it points to."""
    import stat

    out = []
    for root, dirs, files in os.walk(directory, followlinks=False):
        for name in sorted(dirs + files):
            path = Path(root) / name
            rel = path.relative_to(directory).as_posix()
            mode = path.lstat().st_mode
            if stat.S_ISLNK(mode):
                out.append(f"{rel} -> {os.readlink(path)}")
            elif not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                out.append(f"{rel} (not a regular file)")
    return sorted(out)


def folder_result(manifest: Mapping[str, Any], directory: Path, expected_files: set[str] | None = None,
                  derived: list[Check] | None = None) -> ArtifactResult:
    """Every file in the folder is the manifest, an artifact (or inside a package artifact), or one of its hashed
    `files`; others are named. `expected_files`: what the exporter writes besides the artifacts for this
    manifest's artifacts (the only paths `files` may list, and each of them must be listed); `derived`: the
    checks of those files' contents (`recompute`), reported beside."""

    known = {MANIFEST_NAME} | {a["path"] for a in manifest["artifacts"]}
    problems, warnings, checked = [], [], []
    foreign: list[str] = []
    if expected_files is not None:
        listed = {item["path"] for item in manifest.get("files", []) or []}
        foreign = sorted(listed - expected_files)
        unlisted = sorted(expected_files - listed)
        if foreign:
            problems.append(f"the manifest's files lists {', '.join(foreign[:4])}, which the exporter does not write"
                            + (f" (… {len(foreign)} in all)" if len(foreign) > 4 else ""))
        if unlisted:
            problems.append(f"the exporter writes {', '.join(unlisted[:4])} for these artifacts, but the manifest's "
                            "files does not list " + ("it" if len(unlisted) == 1 else f"them ({len(unlisted)})"))
    foreign_paths = set(foreign) if expected_files is not None else set()
    odd = special_entries(directory)
    if odd:
        problems.append(f"{len(odd)} entr{'y' if len(odd) == 1 else 'ies'} the exporter never writes (it writes "
                        f"regular files and folders only): {', '.join(odd[:4])}" + (" …" if len(odd) > 4 else ""))
    for item in manifest.get("files", []) or []:
        known.add(item["path"])
        path = directory / item["path"]
        if item["path"] in foreign_paths:  # named above: not read (it may be anything, of any size)
            continue
        if path.is_symlink() or not path.is_file():
            problems.append(f"{item['path']} is missing")
        elif file_sha256(path) != item["sha256"]:
            problems.append(f"{item['path']} changed after export (sha256 {file_sha256(path)[:12]}… != manifest "
                            f"{item['sha256'][:12]}…)")
        else:
            checked.append(item["path"])
    unexpected = sorted(p.relative_to(directory).as_posix() for p in directory.rglob("*")
                        if (p.is_file() or p.is_symlink()) and not within_artifact(p.relative_to(directory).as_posix(),
                                                                                    known))
    models = [u for u in unexpected if is_model_file(u)]
    others = [u for u in unexpected if u not in models]
    if models:
        problems.append(f"unexpected model file(s) the manifest does not hash: {', '.join(models[:8])}")
    if others:
        warnings.append(f"unexpected file(s), not verified: {', '.join(others[:8])}"
                        + (f" … ({len(others)} in all)" if len(others) > 8 else ""))
    details = {"hashed": checked, "unexpected": unexpected, "unexpected_models": models, "warnings": warnings}
    if problems:
        check = Check("files", "failed", "; ".join(problems + warnings), details)
    else:
        check = Check("files", "passed", f"{len(known)} file(s) accounted for"
                      + (f"; warning: {warnings[0]}" if warnings else ""), details)
    return ArtifactResult(name="folder", format="-", precision="-", runtime="-", path=".", size_bytes=None,
                          checks=[check, *(derived or [])])
