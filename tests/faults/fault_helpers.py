"""Helpers and fixtures of the toolchain's fault suite, imported by name (a conftest.py here would shadow
`tests/conftest.py`, which other test modules import as `conftest`)."""
import pytest

from tinyio_export.cli import main


@pytest.fixture
def cli(capsys):
    """Run `tinyio-export ARGS`; returns (exit code, stdout, stderr)."""
    def run(*argv):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse's refusals
            code = exc.code
        out, err = capsys.readouterr()
        return code, out, err
    return run


def one_line_error(err: str) -> bool:
    """The promise for unusable input: one line on stderr, `tinyio-export: error: ...`, no traceback."""
    lines = err.strip().splitlines()
    return len(lines) == 1 and lines[0].startswith("tinyio-export") and ": error: " in lines[0]
