"""The drive's non-volatile memory: what CiA 301 "store parameters" (0x1010) keeps across a
reset, in memory and optionally in a JSON file (``sim-drive --store``)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any


class ParameterStore:
    """Saved object values ``{(index, sub): value}``, read at power-on and at reset node.

    Parameters
    ----------
    path : path or None
        JSON file that keeps them across runs; None keeps them in memory only.
    keys : iterable of (index, sub)
        The objects "save" keeps.
    """

    def __init__(self, path: str | Path | None, keys: Iterable[tuple[int, int]]):
        self.path = Path(path) if path is not None else None
        self.keys = tuple(keys)
        self.saved: dict[tuple[int, int], Any] = {}
        if self.path is not None and self.path.exists():
            rows = json.loads(self.path.read_text())
            self.saved = {(int(i), int(s)): v for i, s, v in rows}

    def save(self, values: dict[tuple[int, int], Any]) -> None:
        self.saved = {key: values[key] for key in self.keys if key in values}
        if self.path is not None:
            rows = [[i, s, v] for (i, s), v in self.saved.items()]
            self.path.write_text(json.dumps(rows, indent=1))

    def clear(self) -> None:
        """Restore defaults (0x1011): forget what was saved; it takes effect at the next reset."""
        self.saved = {}
        if self.path is not None and self.path.exists():
            self.path.unlink()
