"""Files: written atomically (no half-written file ever has the final name) and hashed.

An artifact is a file or a package directory (Core ML's `.mlpackage`): `artifact_sha256`, `artifact_size`,
`artifact_exists` and `remove_artifact` treat a package as one artifact (one hash over its sorted relative paths
and their bytes), so the manifest, verify's file check and its folder check see it whole."""
from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any


def atomic_write(path: str | os.PathLike, write: Any) -> Path:
    """Call write(tmp_path) then rename onto `path`, so no half-written file ever has the final name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a finished file gets the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_dir(path: str | os.PathLike, write: Any) -> Path:
    """Call write(tmp_dir) then rename the directory onto `path` (which must not exist yet); the temporary name
    keeps `path`'s suffix (writers such as coremltools' `save` go by it) and starts with a dot."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent))
    tmp.rmdir()  # the writer creates it
    try:
        write(tmp)
        _usual_permissions(tmp)
        os.replace(tmp, path)
    except BaseException:
        remove_artifact(tmp)
        raise
    return path


def _usual_permissions(root: Path) -> None:
    """Directories 0777 and files 0666 less the umask (a writer's temporary folders make them 0700 / 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    for folder, _dirs, files in os.walk(root):
        os.chmod(folder, 0o777 & ~umask)
        for name in files:
            if not (Path(folder) / name).is_symlink():
                os.chmod(Path(folder) / name, 0o666 & ~umask)


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    _update_with_file(digest, Path(path))
    return digest.hexdigest()


def _update_with_file(digest: Any, path: Path) -> None:
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)


def package_files(path: str | os.PathLike) -> list[Path]:
    """Every entry under the package directory `path` that is not a directory (files, symlinks), sorted by its
    relative POSIX path; symlinked directories are not followed."""
    root = Path(path)
    found = []
    for folder, dirs, files in os.walk(root, followlinks=False):
        found += [Path(folder) / name for name in files]
        found += [Path(folder) / name for name in dirs if (Path(folder) / name).is_symlink()]
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


def tree_sha256(path: str | os.PathLike) -> str:
    """One sha256 of a directory: for each file in sorted order, its relative POSIX path, a NUL, its size (8 bytes,
    big-endian) and its bytes; a symlink counts as its target string. Renaming, adding, removing or changing
    any file changes it; the file times and the directory's own path do not."""
    root = Path(path)
    digest = hashlib.sha256()
    for item in package_files(root):
        rel = item.relative_to(root).as_posix().encode()
        if item.is_symlink():
            target = os.readlink(item).encode()
            digest.update(rel + b"\0link\0" + len(target).to_bytes(8, "big") + target)
            continue
        digest.update(rel + b"\0" + item.stat().st_size.to_bytes(8, "big"))
        _update_with_file(digest, item)
    return digest.hexdigest()


def artifact_exists(path: str | os.PathLike) -> bool:
    """A file, or a package directory (not a symlink to one)."""
    path = Path(path)
    return path.is_file() or (path.is_dir() and not path.is_symlink())


def artifact_sha256(path: str | os.PathLike) -> str:
    """`file_sha256` of a file, `tree_sha256` of a package directory."""
    return tree_sha256(path) if Path(path).is_dir() else file_sha256(path)


def artifact_size(path: str | os.PathLike) -> int:
    """The size of a file, or the summed sizes of the files in a package directory."""
    path = Path(path)
    if not path.is_dir():
        return path.stat().st_size
    return sum(p.lstat().st_size for p in package_files(path))


def remove_artifact(path: str | os.PathLike) -> None:
    """Remove a file or a package directory; nothing when it does not exist."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def within_artifact(rel: str, artifacts: set[str]) -> bool:
    """Whether the relative path `rel` is one of `artifacts` or inside one of them (a file of a package)."""
    parts = rel.split("/")
    return any("/".join(parts[:i]) in artifacts for i in range(1, len(parts) + 1))
