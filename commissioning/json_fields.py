"""Reading a JSON input strictly (bounded in size and nesting) and taking its fields typed and in
range, every failure a :class:`~commissioning.errors.UsageError` of one line naming the file and
the field's dotted path (:mod:`commissioning.result_check` checks a result.json with it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UsageError

#: Largest result.json read, bytes (the tool's own are ~0.2 MB: a 200-point FRF).
MAX_RESULT_BYTES = 20_000_000

#: Deepest nesting of lists and objects accepted in a JSON or TOML input (the tool's own: 4).
MAX_NESTING = 32


def read_json_file(path: Path, what: str = "result") -> Any:
    """The JSON in ``path``, bounded in size and nesting.

    Raises
    ------
    UsageError
        Unreadable, too large, not JSON, or nested deeper than :data:`MAX_NESTING`.
    """
    try:
        size = path.stat().st_size
        if size > MAX_RESULT_BYTES:
            raise UsageError(f"{path} is {size / 1e6:.1f} MB: too large for a {what} file "
                             f"(at most {MAX_RESULT_BYTES / 1e6:g} MB)")
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"cannot read {path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    try:
        data = json.loads(text)
    except RecursionError:
        raise UsageError(f"{path} is nested too deeply (at most {MAX_NESTING} levels)") from None
    except ValueError as exc:
        raise UsageError(f"cannot read {path}: not valid JSON ({exc})") from exc
    check_nesting(data, str(path))
    return data


def check_nesting(data: Any, where: str, limit: int = MAX_NESTING) -> None:
    """Refuse lists and tables nested deeper than ``limit`` (without recursion)."""
    stack = [(data, 1)]
    while stack:
        obj, depth = stack.pop()
        if isinstance(obj, Mapping):
            children = obj.values()
        elif isinstance(obj, list):
            children = obj
        else:
            continue
        if depth > limit:
            raise UsageError(f"{where} is nested too deeply (more than {limit} levels)")
        stack.extend((c, depth + 1) for c in children)


#: How a failure names the kinds :meth:`Fields.items` takes.
_KIND_NAMES = {dict: "an object", str: "a string"}


class Fields:
    """Typed access to the fields of one file, each failure naming the field's dotted path."""

    def __init__(self, where: str):
        self.where = where

    def fail(self, path: str, problem: str) -> UsageError:
        return UsageError(f"{self.where}: {path} {problem}")

    def _container(self, d: Mapping[str, Any], key: str, path: str, required: bool, kind: type,
                   what: str) -> Any:
        """``d[key]`` when it is a ``kind``; None when absent and not ``required``."""
        v = d.get(key)
        if v is None and not required:
            return None
        if v is None:
            raise self.fail(path, "is missing")
        if not isinstance(v, kind):
            raise self.fail(path, f"must be {what}, got {show(v)}")
        return v

    def section(self, d: Mapping[str, Any], key: str, path: str, required: bool = True) -> dict | None:
        return self._container(d, key, path, required, dict, "an object")

    def array(self, d: Mapping[str, Any], key: str, path: str, required: bool = True) -> list | None:
        return self._container(d, key, path, required, list, "a list")

    def items(self, d: Mapping[str, Any], key: str, path: str, kind: type = dict,
              required: bool = True) -> list[tuple[str, Any]]:
        """``(path[n], item)`` for the items of the list ``d[key]``, each a ``kind`` (dict: an
        object, str: a string); [] when absent and not ``required``."""
        out = []
        for n, v in enumerate(self.array(d, key, path, required) or []):
            item_path = f"{path}[{n}]"
            if not isinstance(v, kind):
                raise self.fail(item_path, f"must be {_KIND_NAMES[kind]}, got {show(v)}")
            out.append((item_path, v))
        return out

    def number(self, d: Mapping[str, Any], key: str, path: str, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False, required: bool = True,
               rule: str | None = None) -> float | None:
        """A finite number (not a bool) in [lo, hi] ((lo, hi] with ``lo_open``)."""
        if key not in d or d[key] is None:
            if required:
                raise self.fail(path, "is missing")
            return None
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(path, f"= {show(v)} is not a number")
        x = float(v)
        if not math.isfinite(x):
            raise self.fail(path, f"= {show(v)} is not finite")
        below = lo is not None and (x <= lo if lo_open else x < lo)
        if below or (hi is not None and x > hi):
            raise self.fail(path, f"= {x:g} is out of range ({rule or value_range(key, lo, hi, lo_open)})")
        return x

    def numbers(self, d: Mapping[str, Any], key: str, path: str, n: int | None = None,
                min_n: int = 1, required: bool = True) -> np.ndarray | None:
        """A list of finite numbers (``n`` of them, or at least ``min_n``)."""
        v = self.array(d, key, path, required)
        if v is None:
            return None
        if n is not None and len(v) != n:
            raise self.fail(path, f"has {len(v)} values, expected {n}")
        if len(v) < min_n:
            raise self.fail(path, f"has {len(v)} values, expected at least {min_n}")
        for k, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise self.fail(f"{path}[{k}]", f"= {show(x)} is not a finite number")
        return np.asarray(v, float)

    def text(self, d: Mapping[str, Any], key: str, path: str, required: bool = False) -> str | None:
        v = d.get(key)
        if v is None and not required:
            return None
        if not isinstance(v, str):
            raise self.fail(path, f"must be a string, got {show(v)}")
        return v


def value_range(key: str, lo: float | None, hi: float | None, lo_open: bool) -> str:
    """The rule ``lo <= key <= hi`` (``<`` with ``lo_open``) as a message states it."""
    left = "" if lo is None else f"{lo:g} {'<' if lo_open else '<='} "
    right = "" if hi is None else f" <= {hi:g}"
    return f"{left}{key}{right}"


def show(v: Any) -> str:
    """``v`` as a message quotes it: JSON's spelling of true/false/null, at most 40 characters."""
    text = json.dumps(v) if isinstance(v, (bool, type(None))) else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."
