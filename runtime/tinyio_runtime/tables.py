"""Tables of numbers in text files, read in blocks into arrays allocated once: what every CSV-like reader
of the runtime shares (this project's CSV, Sensor Logger's and phyphox's exports).

* :class:`Source`: a file to read, plain or gzip-compressed (told by its magic bytes, not its name), or a
  member of a zip archive; :class:`FileSet`: the files of a folder or of a zip archive, by relative name.
* :func:`read_table`: the header, then the selected columns, parsed ``TABLE_BLOCK_ROWS`` lines at a time into
  arrays sized from the line count, so memory is the arrays plus one block whatever the file's length.
  Delimiter ``,``, ``;`` or tab (told by the header), decimal point or decimal comma (told by the first
  lines); non-numeric or empty fields become NaN, rows with a wrong field count are skipped and counted.

Any read failure (a corrupt gzip stream or zip member, a truncated file, text that is not UTF-8) is one
:class:`~tinyio_runtime.recording.RecordingError` line naming the file. Standard library and numpy only.
"""

from __future__ import annotations

import csv
import gzip
import itertools
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from .recording import RecordingError

GZIP_MAGIC = b"\x1f\x8b"
ZIP_MAGIC = b"PK\x03\x04"
TABLE_BLOCK_ROWS = 65536  # rows parsed at a time: a few MB of text whatever the file's length
READ_CHUNK = 1 << 20  # bytes per read
MAX_LINE_BYTES = 65536  # a longer line is no table row (nor log record): skipped and counted, never held whole
DELIMITERS = (",", ";", "\t")
# what a failed read raises: gzip (BadGzipFile is an OSError), zlib inside gzip and zip, a cut stream, zip
READ_ERRORS = (OSError, EOFError, zlib.error, zipfile.BadZipFile)


def read_error(name: str, exc: BaseException) -> RecordingError:
    """One line for a failed read of ``name``: corrupt compressed data named as such (the file is damaged:
    nothing after the damage can be trusted), other errors with their reason."""
    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    if isinstance(exc, EOFError):
        return RecordingError(f"{name}: cannot read (the compressed data ends early: the file is truncated; "
                              f"copy it again)")
    if isinstance(exc, (zlib.error, zipfile.BadZipFile, gzip.BadGzipFile)):
        return RecordingError(f"{name}: corrupt compressed data ({reason}); the file is damaged: copy it again "
                              f"from the phone or its source")
    return RecordingError(f"{name}: cannot read ({reason})")


@dataclass(frozen=True)
class Source:
    """A file to read: ``path`` itself (decompressed when its first bytes are gzip's), or the member
    ``member`` of the zip archive at ``path``."""

    path: Path
    member: Optional[str] = None

    @property
    def name(self) -> str:
        """For messages: the path, or ``archive.zip:member``."""
        return f"{self.path}:{self.member}" if self.member else str(self.path)

    @property
    def basename(self) -> str:
        return PurePosixPath(self.member).name if self.member else self.path.name

    def open_binary(self):
        """The decompressed bytes as a binary stream (close it). Raises the errors of :data:`READ_ERRORS`."""
        if self.member is not None:
            archive = zipfile.ZipFile(self.path)
            try:
                stream = archive.open(self.member)
            except BaseException:
                archive.close()
                raise
            return _Closing(stream, archive)
        with open(self.path, "rb") as f:
            magic = f.read(2)
        return gzip.open(self.path, "rb") if magic == GZIP_MAGIC else open(self.path, "rb")

    def head(self, size: int = 4096) -> bytes:
        """The first ``size`` decompressed bytes; b"" when the file cannot be read (a sniff never raises)."""
        try:
            with self.open_binary() as f:
                return f.read(size)
        except READ_ERRORS:
            return b""

    def count_lines(self) -> int:
        """Newlines in the decompressed bytes, counted in :data:`READ_CHUNK` reads: an upper bound on the
        rows, for sizing arrays. Raises :class:`RecordingError`."""
        count = 0
        try:
            with self.open_binary() as f:
                for chunk in iter(lambda: f.read(READ_CHUNK), b""):
                    count += chunk.count(b"\n")
        except READ_ERRORS as exc:
            raise read_error(self.name, exc) from None
        return count


class _Closing:
    """A zip member stream that closes its archive with it."""

    def __init__(self, stream, archive):
        self._stream, self._archive = stream, archive

    def read(self, size: int = -1) -> bytes:
        return self._stream.read(size)

    def close(self) -> None:
        try:
            self._stream.close()
        finally:
            self._archive.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def is_zip(path) -> bool:
    """Does ``path`` start like a zip archive (its magic bytes, not its name)?"""
    try:
        with open(path, "rb") as f:
            return f.read(4) == ZIP_MAGIC
    except OSError:
        return False


@dataclass
class FileSet:
    """The files of a folder (recursively) or of a zip archive: relative POSIX name -> :class:`Source`.
    Hidden files and folders (``.name``, macOS's ``__MACOSX``) are left out."""

    root: Path
    files: Dict[str, Source] = field(default_factory=dict)

    @classmethod
    def of(cls, path) -> "FileSet":
        """The files at ``path`` (a folder or a zip archive). Raises :class:`RecordingError`."""
        root = Path(path)
        found: Dict[str, Source] = {}
        if root.is_dir():
            for p in sorted(q for q in root.rglob("*") if q.is_file()):
                rel = p.relative_to(root).as_posix()
                if not _hidden(rel):
                    found[rel] = Source(p)
        else:
            try:
                with zipfile.ZipFile(root) as archive:
                    names = [i.filename for i in archive.infolist() if not i.is_dir()]
            except READ_ERRORS as exc:
                raise RecordingError(f"{root}: not a readable zip archive ({exc})") from None
            found = {n: Source(root, n) for n in sorted(names) if not _hidden(n)}
        return cls(root, found)

    def by_basename(self, name: str) -> List[Source]:
        """The files called ``name`` (case-insensitive) in any subfolder, shallowest first."""
        want = name.casefold()
        hits = [(rel.count("/"), rel) for rel, s in self.files.items() if s.basename.casefold() == want]
        return [self.files[rel] for _, rel in sorted(hits)]

    def with_suffix(self, suffix: str) -> List[Source]:
        """The files whose name ends with ``suffix`` (case-insensitive)."""
        return [s for rel, s in self.files.items() if rel.casefold().endswith(suffix.casefold())]


def _hidden(rel: str) -> bool:
    return any(part.startswith(".") or part == "__MACOSX" for part in PurePosixPath(rel).parts)


def _parse_float(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return float("nan")


def parse_block(lines: List[str], ncol: int, cols: Sequence[int], delimiter: str = ",") -> Tuple[np.ndarray, int]:
    """The selected columns of a block of body lines ``(rows, len(cols))`` and the malformed-row count.

    A clean numeric block goes through numpy's parser; a block with a bad field or row goes field by
    field (non-numeric or empty fields become NaN, rows with a wrong field count are skipped).
    """
    cols = list(cols)
    try:
        data = np.loadtxt(lines, delimiter=delimiter, ndmin=2, dtype=np.float64)
        if data.shape[1] == ncol:
            return data[:, cols], 0
    except ValueError:
        pass
    rows, malformed = [], 0
    for rec in csv.reader(lines, delimiter=delimiter):
        if not rec or (len(rec) == 1 and not rec[0].strip()):
            continue
        if len(rec) != ncol:
            malformed += 1
            continue
        rows.append([_parse_float(rec[i]) for i in cols])
    return np.array(rows, np.float64).reshape(-1, len(cols)), malformed


class ColumnArrays:
    """Fields of a table (column ranges of the parsed blocks), each an array allocated once and filled block
    by block (grown only if the line count underestimated the rows, e.g. CR-only line ends), so the peak is
    the fields themselves plus one block."""

    def __init__(self, capacity: int, spans: Sequence[Tuple[int, int]]):
        self.spans = tuple(spans)
        self.arrays = [np.empty((max(capacity, 1), hi - lo)) for lo, hi in self.spans]
        self.rows = 0

    def append(self, block: np.ndarray) -> None:
        n = block.shape[0]
        if self.rows + n > self.arrays[0].shape[0]:
            size = max(2 * self.arrays[0].shape[0], self.rows + n)
            self.arrays = [np.concatenate([a[:self.rows], np.empty((size - self.rows, a.shape[1]))])
                           for a in self.arrays]
        for a, (lo, hi) in zip(self.arrays, self.spans):
            a[self.rows:self.rows + n] = block[:, lo:hi]
        self.rows += n

    def result(self) -> list:
        """The fields trimmed to the rows read (views: over-allocation is at most the skipped lines)."""
        return [a[:self.rows] for a in self.arrays]


def split_header(line: str, delimiter: Optional[str] = None) -> Tuple[List[str], str]:
    """The names of a header line (quotes and a leading ``#`` stripped) and its delimiter (the one of
    :data:`DELIMITERS` it has most of, when not given)."""
    if delimiter is None:
        delimiter = max(DELIMITERS, key=line.count)
    names = [h.strip().lstrip("#").strip() for h in next(csv.reader([line], delimiter=delimiter), [])]
    return names, delimiter


class LineReader:
    """The lines of a binary stream, read :data:`READ_CHUNK` bytes at a time: CR, LF and CRLF line ends alike
    (blank lines dropped), and a line longer than ``max_len`` bytes skipped without ever being held whole
    (counted in :attr:`overlong`), so one 50 MB line costs no more memory than a short one."""

    def __init__(self, stream, max_len: int = MAX_LINE_BYTES):
        self.stream, self.max_len = stream, max_len
        self.overlong = 0

    def blocks(self, block_lines: int = TABLE_BLOCK_ROWS) -> Iterator[List[bytes]]:
        """Lists of at most ``block_lines`` non-blank lines (without their line ends), in file order: the
        lines of one :data:`READ_CHUNK` read at a time, so a block holds about 1 MB of text."""
        pending, skipping = b"", False
        while True:
            chunk = self.stream.read(READ_CHUNK)
            if not chunk:
                break
            lines = (pending + chunk).replace(b"\r", b"\n").split(b"\n")
            del chunk
            pending = lines.pop()
            if skipping and lines:  # the first piece ends the overlong line being skipped
                lines.pop(0)
                skipping = False
            if skipping:
                pending = b""
                continue
            if len(pending) > self.max_len:
                pending, skipping = b"", True
                self.overlong += 1
            kept = [ln for ln in lines if len(ln) <= self.max_len and ln.strip()]
            self.overlong += sum(1 for ln in lines if len(ln) > self.max_len)
            del lines
            for start in range(0, len(kept), block_lines):
                piece = [kept[start:start + block_lines]]
                if start + block_lines >= len(kept):
                    del kept  # the last piece: nothing of this chunk stays alive while it is used
                yield piece.pop()
        if pending.strip() and not skipping:
            yield [pending]


def _decode(lines: List[bytes], first: bool) -> List[str]:
    text = b"\n".join(lines).decode("utf-8")
    if first and text.startswith("\ufeff"):
        text = text[1:]
    return text.split("\n")


def iter_blocks(blocks: Iterator[List[str]], ncol: int, cols: Sequence[int],
                delimiter: str) -> Iterator[Tuple[np.ndarray, int]]:
    """``(block, malformed)`` per block of body lines. A decimal comma (``1,5`` with ``;`` or tab
    delimiters) is told from the first block and read as a point."""
    decimal_comma = None
    for lines in blocks:
        if decimal_comma is None:
            decimal_comma = delimiter != "," and any("," in ln for ln in lines[:50])
        if decimal_comma:
            lines = [ln.replace(",", ".") for ln in lines]
        yield parse_block(lines, ncol, cols, delimiter)


def _text_blocks(reader: LineReader, block_rows: int) -> Iterator[List[str]]:
    for k, lines in enumerate(reader.blocks(block_rows)):
        text = [_decode(lines, k == 0)]
        del lines  # only the decoded lines stay alive while the caller parses them
        yield text.pop()


@dataclass
class Table:
    """What :func:`read_table` read: the header, the fields (one array per span), rows, malformed rows
    (a wrong field count, or longer than :data:`MAX_LINE_BYTES`) and the delimiter."""

    header: List[str]
    fields: list
    rows: int
    malformed: int
    delimiter: str


def read_header(source: Source, delimiter: Optional[str] = None) -> Tuple[List[str], str]:
    """The header names and delimiter of ``source`` (see :func:`split_header`). Raises RecordingError."""
    try:
        with source.open_binary() as f:
            first = next(LineReader(f).blocks(1), [b""])[0]
        return split_header(_decode([first], True)[0], delimiter)
    except UnicodeDecodeError:
        raise RecordingError(f"{source.name}: not a UTF-8 text file") from None
    except READ_ERRORS as exc:
        raise read_error(source.name, exc) from None


def read_table(source: Source, select: Callable[[List[str]], Sequence[int]],
               spans: Optional[Sequence[Tuple[int, int]]] = None, *, delimiter: Optional[str] = None,
               block_rows: int = TABLE_BLOCK_ROWS) -> Table:
    """Read the columns ``select(header)`` (indices; it raises RecordingError naming what is missing) of
    ``source`` block by block. ``spans`` splits the selected columns into fields (default: one field of all
    of them). Peak memory is the fields plus one block. Raises :class:`RecordingError`."""
    capacity = source.count_lines()
    try:
        with source.open_binary() as f:
            reader = LineReader(f)
            blocks = _text_blocks(reader, block_rows)
            first = next(blocks, [""])
            header, delim = split_header(first[0], delimiter)
            cols = list(select(header))
            fields = ColumnArrays(capacity, spans or ((0, len(cols)),))
            malformed = 0
            body = itertools.chain([first[1:]] if len(first) > 1 else [], blocks)
            for block, bad in iter_blocks(body, len(header), cols, delim):
                fields.append(block)
                malformed += bad
            malformed += reader.overlong
    except UnicodeDecodeError:
        raise RecordingError(f"{source.name}: not a UTF-8 text file") from None
    except csv.Error as exc:
        raise RecordingError(f"{source.name}: not a readable CSV file ({exc})") from None
    except READ_ERRORS as exc:
        raise read_error(source.name, exc) from None
    return Table(header, fields.result(), fields.rows, malformed, delim)
