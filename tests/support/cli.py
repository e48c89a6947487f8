"""What a refusal of a command must look like (exit code, one line, no traceback)."""

from __future__ import annotations

from click.testing import Result

ERROR_PREFIX = "commission: error: "


def one_line_error(result: Result, code: int = 2, *, prefix: str = ERROR_PREFIX, alone: bool = False) -> str:
    """The command failed with exit ``code`` and said why in exactly one line starting with
    ``prefix``, with no traceback; ``alone``: that line is all it wrote to stderr. Returns the line."""
    assert result.exit_code == code, (result.exit_code, result.output, repr(result.exception))
    said = [line for line in result.stderr.splitlines() if line.strip()]
    lines = [line for line in said if line.startswith(prefix)]
    assert len(lines) == 1, result.stderr
    assert not alone or said == lines, result.stderr
    assert "Traceback" not in result.output
    return lines[0]
