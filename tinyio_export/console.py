"""Terminal output shared by the commands: aligned tables, step timing, a progress bar (all on stderr
except tables, which are the commands' output)."""
from __future__ import annotations

import sys
import textwrap
import time
from contextlib import contextmanager
from typing import Iterator, Sequence


def table(headers: Sequence[str], rows: Sequence[Sequence[object]], *, align: str | None = None) -> str:
    """A plain-text table; `align` is one char per column, 'l' or 'r' (default: first left, rest right)."""
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    align = align or "l" + "r" * (len(headers) - 1)

    def fmt(row: list[str]) -> str:
        return "  ".join(c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(row, widths, align)).rstrip()
    lines = [fmt(cells[0]), "  ".join("-" * w for w in widths)] + [fmt(r) for r in cells[1:]]
    return "\n".join(lines)


def footnotes(notes: Sequence[str], width: int = 110) -> str:
    """Notes under a table, one `* ` item each, wrapped to `width` with a hanging indent."""
    return "\n".join(textwrap.fill(n, width, initial_indent="* ", subsequent_indent="  ") for n in notes)


def info(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@contextmanager
def step(name: str, quiet: bool = False) -> Iterator[dict]:
    """Announce a step on stderr and report its time when it ends; yields a dict for a closing note."""
    start = time.perf_counter()
    note: dict = {}
    if not quiet:
        print(f"• {name} …", file=sys.stderr, flush=True)
    try:
        yield note
    except BaseException:
        if not quiet:
            print(f"✗ {name} failed after {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)
        raise
    note["seconds"] = time.perf_counter() - start
    if not quiet:
        extra = f" ({note['detail']})" if note.get("detail") else ""
        print(f"✓ {name}: {note['seconds']:.1f} s{extra}", file=sys.stderr, flush=True)


class Progress:
    """A one-line progress bar on stderr (redrawn only when it changes, quiet off a terminal)."""

    def __init__(self, total: int, label: str = "", *, enabled: bool | None = None) -> None:
        self.total, self.label, self.done = max(1, total), label, 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = ""
        self.suffix = ""

    def update(self, n: int = 1, suffix: str | None = None) -> None:
        self.done += n
        if suffix is not None:
            self.suffix = suffix
        if not self.enabled:
            return
        frac = min(1.0, self.done / self.total)
        bar = "#" * int(frac * 30)
        elapsed = time.perf_counter() - self.start
        line = f"\r{self.label} [{bar:<30}] {self.done}/{self.total} {elapsed:5.1f}s {self.suffix}"
        if line != self._last:
            sys.stderr.write(line)
            sys.stderr.flush()
            self._last = line

    def close(self) -> None:
        if self.enabled and self._last:
            sys.stderr.write("\n")
            sys.stderr.flush()
