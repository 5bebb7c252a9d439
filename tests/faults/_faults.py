"""Shared pieces of the fault suite: one small export (the export tests' own), copies of it, the CLI."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from test_export import small_export  # noqa: F401  (one export per session, shared with tests/test_export.py)

from tinyio_export.cli import main
from tinyio_export.util.files import file_sha256

FAST = ["--windows", "64", "--seconds", "40"]


def copy_export(tmp_path: Path) -> tuple[Path, Path, dict]:
    """(checkpoint, a private copy of the export folder, its manifest)."""
    _, ckpt, _, out, _ = small_export()
    dst = tmp_path / "artifacts"
    shutil.copytree(out, dst)
    return ckpt, dst, read_manifest(dst)


def read_manifest(directory: Path) -> dict:
    return json.loads((directory / "manifest.json").read_text())


def write_manifest(directory: Path, manifest: dict) -> None:
    (directory / "manifest.json").write_text(json.dumps(manifest, indent=2))


def entry(manifest: dict, name: str) -> dict:
    return next(a for a in manifest["artifacts"] if a["name"] == name)


def put_file(directory: Path, manifest: dict, slot: str, source: Path) -> None:
    """Copy `source` over the `slot` artifact and update the manifest's sha256 and size to match it."""
    target = directory / entry(manifest, slot)["path"]
    shutil.copyfile(source, target)
    entry(manifest, slot).update(sha256=file_sha256(target), size_bytes=target.stat().st_size)
    write_manifest(directory, manifest)


def run(capsys, *argv) -> tuple[int, str, str]:
    """`tinyio-export ARGV` in-process: (exit code, stdout, stderr)."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def verify_cli(capsys, ckpt: Path, directory: Path, *extra) -> tuple[int, str, str]:
    return run(capsys, "verify", ckpt, directory, *FAST, *extra)


def one_line_error(code: int, err: str, expected: str) -> None:
    """Exit 2 with one `tinyio-export: error:` line holding `expected`, and no traceback."""
    lines = [line for line in err.splitlines() if line.startswith("tinyio-export: error:")]
    assert code == 2, err
    assert len(lines) == 1 and expected in lines[0], err
    assert "Traceback" not in err
