"""Outputs never destroy inputs: the one rule every command of both tools applies before any work.

An output path is refused when it *is* one of the command's inputs, *contains* one (a folder that would be
replaced or emptied: `export d/my.pt --out d --force`), or *lies inside* one (a file written into the folder
being read or checked: `verify CKPT A --junit A/tinyio.onnx`). Paths are compared after resolving symlinks and
`..`, and two existing paths that are the same file (a hard link) count as the same. Two outputs of one command
that overlap are refused the same way (`--out x.csv --plot x.csv`).

`tinyio_export.writes.refuse_overlaps` raises its OutputError from `overlap_problem`; `tinyio-reckon` prints it.
Standard library only (the runtime stands alone).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Optional, Union

PathLike = Union[str, "os.PathLike[str]"]


def _resolved(path: PathLike) -> Path:
    """`path` made absolute with symlinks and `..` resolved as far as it exists (the rest taken as written)."""
    return Path(os.path.realpath(os.path.abspath(os.fspath(path))))


def _same_file(a: PathLike, b: PathLike) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def _relation(output: PathLike, source: PathLike) -> Optional[str]:
    """How `output` overlaps `source`: 'is', 'contains', 'lies inside', or None."""
    out, src = _resolved(output), _resolved(source)
    if out == src or _same_file(output, source):
        return "is"
    if out in src.parents:
        return "contains"
    if src in out.parents:
        return "lies inside"
    return None


def overlap_problem(outputs: Mapping[str, Optional[PathLike]],
                    inputs: Mapping[str, Optional[PathLike]]) -> Optional[str]:
    """One line naming the first output that is, contains or lies inside an input (or another output), else None.

    `outputs`: flag -> path (e.g. {"--out": "d"}); `inputs`: what it is -> path (e.g. {"the checkpoint": "d/my.pt"});
    None values are skipped (an option not given).
    """
    given_out = [(flag, path) for flag, path in outputs.items() if path is not None and str(path) != ""]
    given_in = [(what, path) for what, path in inputs.items() if path is not None and str(path) != ""]
    for flag, out in given_out:
        for what, src in given_in:
            relation = _relation(out, src)
            if relation is not None:
                return (f"{flag} {out} {relation} {what} ({src}): an output must not be, contain or lie inside "
                        "an input, which writing it would overwrite or delete; choose another path")
    for i, (flag, out) in enumerate(given_out):
        for other_flag, other in given_out[i + 1:]:
            relation = _relation(out, other)
            if relation is not None:
                return f"{flag} {out} {relation} {other_flag} {other}: two outputs must not overlap; choose another"
    return None
