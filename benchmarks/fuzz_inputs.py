"""Fuzzing every file the tool reads through the real CLI: result.json, the config TOML, plant files, traces.

``python -m benchmarks.fuzz_inputs [--examples N] [--seed S]`` generates N inputs of each kind
with hypothesis, feeds each to ``commission`` in-process (click's test runner on
``commissioning.cli.main``) and prints a table: the kind, the examples, the exits by code, and
the internal errors (exit 1 or ``internal error`` on stderr), which must be 0. The inputs that
gave one are kept in the folder it names. ``tests/faults/test_faults_fuzz.py`` runs a
derandomized subset of the same strategies in the default test run.

Each kind and the exits it may give:

=========  ============================================================  ==================
kind       command                                                       expected exits
=========  ============================================================  ==================
result     ``commission apply FILE`` on a bus without a drive            2 refused, 3 valid
config     ``commission --config FILE`` on a bus without a drive         2 refused, 3 valid
plant      ``commission --plant FILE --simulate --dry-run``              2 refused, a valid
                                                                         plant is run only
                                                                         ``--runs`` times
trace      ``commission analyze PATH`` (a bare CSV or a folder)          0, 2, 8
=========  ============================================================  ==================

A valid result or config reaches the bus: there is no drive on it, so the tool exits 3 (no
drive) after a connect timeout shortened to 50 ms for the run (``DriveSession.connect``'s
argument; nothing else changes). The mutated inputs start from a real run of the tool on the
``heavy`` benchmark plant (a result with a filter, and its trace).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import json
import math
import sys
import tempfile
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

KINDS = ("result", "config", "plant", "trace")
EXPECTED = {"result": {2, 3}, "config": {2, 3}, "plant": {2}, "trace": {0, 2, 8}}
JM = 2.8e-4
NO_DRIVE_CONNECT_S = 0.05
BARE_LIMITS = ["--torque-limit", "10", "--speed-limit", "300", "--position-limit", "500",
               "--max-step", "200", "--motor-inertia", str(JM)]


# --- running the CLI -------------------------------------------------------------------------

@dataclasses.dataclass
class CliOutcome:
    exit_code: int
    line: str  # the last line on stderr
    internal: bool


def invoke(args: list[str]) -> CliOutcome:
    """``commission ARGS`` in-process; the exit code and the last stderr line."""
    from click.testing import CliRunner

    from commissioning.cli import main

    r = CliRunner().invoke(main, [str(a) for a in args])
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    last = lines[-1] if lines else ""
    internal = r.exit_code == 1 or "internal error" in r.stderr or (
        r.exception is not None and not isinstance(r.exception, SystemExit))
    return CliOutcome(r.exit_code, last, internal)


@contextlib.contextmanager
def no_drive_quickly() -> Iterator[None]:
    """``DriveSession.connect`` gives up after 50 ms instead of 2 s (there is no drive)."""
    from commissioning import bus

    base = bus.DriveSession

    class QuickSession(base):
        def connect(self, timeout_s: float = NO_DRIVE_CONNECT_S):
            return super().connect(NO_DRIVE_CONNECT_S)

    bus.DriveSession = QuickSession
    try:
        yield
    finally:
        bus.DriveSession = base


def _no_drive_bus() -> list[str]:
    return ["--interface", "virtual", "--channel", f"fuzz-nodrive-{uuid.uuid4().hex[:8]}"]


# --- the base run ------------------------------------------------------------------------------

def base_run(folder: Path) -> Path:
    """``commission --plant heavy --dry-run`` into ``folder``: a real result.json and trace.csv."""
    from benchmarks.plants import by_name

    plant = by_name("heavy").plant.to_dict()
    plant_file = folder / "heavy.toml"
    plant_file.write_text(toml_text(plant))
    out = folder / "base"
    r = invoke(["--plant", plant_file, "--simulate", "--dry-run", "--out", out])
    if r.exit_code != 0:
        raise RuntimeError(f"the base run failed: {r.line}")
    return out


# --- values -------------------------------------------------------------------------------------

def json_values() -> st.SearchStrategy[Any]:
    leaves = (st.none() | st.booleans() | st.integers(-(2**70), 2**70)
              | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
              | st.sampled_from([0, -1, 1e9, 1e308, -1e-300, "0.05", "", "nan"]))
    return st.recursive(leaves, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                    max_size=3),
                        max_leaves=8)


def _numbers() -> st.SearchStrategy[Any]:
    return (st.floats(allow_nan=True, allow_infinity=True)
            | st.floats(min_value=1e-6, max_value=1e3)
            | st.integers(-(2**64), 2**64)
            | st.sampled_from([0, 0.0, -1.0, 1e-12, 1e6, 1e12, 1e308, 10**20]))


def _wrong() -> st.SearchStrategy[Any]:
    return st.booleans() | st.text(max_size=10) | st.lists(st.integers(), max_size=3) | st.just({"a": 1})


# --- TOML out (tomllib only reads) ---------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string for what json escapes
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_text(d: dict[str, Any]) -> str:
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict) and k == "tuning":
            tables.append((k, v))
        else:
            lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
    for name, t in tables:
        lines.append(f"[{name}]")
        lines += [f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in t.items()]
    return "\n".join(lines) + "\n"


def _garbage() -> st.SearchStrategy[bytes]:
    return st.one_of(
        st.binary(max_size=64),
        st.integers(1, 200_000).map(lambda n: b"a = " + b"[" * n + b"]" * n),
        st.integers(1, 200_000).map(lambda n: b"[" * n),
        st.text(max_size=80).map(lambda t: t.encode("utf-8", "surrogatepass")),
        st.just(b"\xef\xbb\xbf"),
    )


# --- result.json ------------------------------------------------------------------------------------

def _paths(obj: Any, prefix: tuple = ()) -> Iterator[tuple]:
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list) and obj:
        for i in sorted({0, len(obj) - 1}):
            yield from _paths(obj[i], prefix + (i,))


def _mutate(base: dict, muts: list[tuple]) -> Any:
    d = copy.deepcopy(base)
    for path, op, value, factor in muts:
        if not path:
            if op == "replace":
                d = value
            continue
        parent = d
        try:
            for k in path[:-1]:
                parent = parent[k]
            key = path[-1]
            if op == "replace":
                parent[key] = value
            elif op == "scale" and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
                parent[key] = parent[key] * factor
            elif op == "delete":
                del parent[key]
            elif op == "add" and isinstance(parent[key], dict):
                parent[key][f"unknown_{abs(hash(str(value))) % 1000}"] = value
            elif op == "truncate" and isinstance(parent[key], list):
                parent[key] = parent[key][: int(abs(factor)) % 4]
            elif op == "repeat" and isinstance(parent[key], list) and parent[key]:
                parent[key] = parent[key] * 7
        except (KeyError, IndexError, TypeError):
            pass
    return d


def result_inputs(base: dict) -> st.SearchStrategy[bytes]:
    paths = list(_paths(base))
    mutation = st.tuples(st.sampled_from(paths),
                         st.sampled_from(["replace", "scale", "delete", "add", "truncate", "repeat"]),
                         json_values(), st.sampled_from([0, -1, 1e9, 1.5, 3.0, -1e-3, 1e300, 7]))
    mutated = st.lists(mutation, min_size=1, max_size=3).map(
        lambda ms: json.dumps(_mutate(base, ms), allow_nan=True).encode())
    return st.one_of(mutated, mutated, mutated, _garbage(), json_values().map(lambda v: json.dumps(v).encode()))


# --- config TOML ----------------------------------------------------------------------------------------

_OPTION_VALUES = {
    "torque-limit": _numbers(), "speed-limit": _numbers(), "position-limit": _numbers(),
    "motor-inertia": _numbers(), "sample-time": _numbers(), "max-step": _numbers(),
    "tpdo-timeout": _numbers(), "bitrate": st.integers(-(2**40), 2**70), "node-id": st.integers(-5, 2**40),
    "yes": st.booleans(), "dry-run": st.booleans(), "paper-mode": st.booleans(), "debug": st.booleans(),
    "plant": st.text(max_size=10), "pacing": st.sampled_from(["realtime", "lockstep", "fast", ""]),
}
_TUNING_VALUES = {
    "n-steps": st.integers(-10, 10**13), "n-grid": st.integers(-10, 10**9),
    "hold-samples": st.integers(-10, 10**9), "paper-mode": st.booleans(),
    "omega-min-rad-s": _numbers(), "omega-max-rad-s": _numbers(), "noise-window-s": _numbers(),
    "rest-window-s": _numbers(), "max-rest-s": _numbers(), "min-coherence": _numbers(),
    "max-fit-uncertainty": _numbers(), "max-fit-deviation": _numbers(), "max-replay-error": _numbers(),
    "speed-margin": _numbers(), "travel-margin": _numbers(),
}


def _table(values: dict[str, st.SearchStrategy]) -> st.SearchStrategy[dict]:
    key = st.sampled_from(sorted(values)) | st.text(min_size=1, max_size=8)
    return st.dictionaries(key, st.just(None), max_size=6).flatmap(
        lambda keys: st.fixed_dictionaries({k: values.get(k, json_values()) | _wrong() for k in keys}))


def config_inputs() -> st.SearchStrategy[bytes]:
    table = st.tuples(_table(_OPTION_VALUES), st.none() | _table(_TUNING_VALUES)).map(
        lambda p: {**{k: v for k, v in p[0].items() if v is not None},
                   **({"tuning": {k: v for k, v in p[1].items() if v is not None}} if p[1] is not None else {})})
    text = table.map(lambda d: _safe_toml(d).encode())
    return st.one_of(text, text, text, _garbage())


def _safe_toml(d: dict) -> str:
    try:
        return toml_text(d)
    except TypeError:
        return ""


# --- plant files ----------------------------------------------------------------------------------------

_PLANT_KEYS = ("Jm", "JL", "Kf", "Bm", "i", "te", "K", "C", "J2", "K2", "C2", "Ks", "noise", "tau_load",
               "encoder_bits")
_TABLE1 = {"Jm": 2.8e-4, "JL": 0.007, "Kf": 0.05, "Bm": 0.032, "i": 5.0, "te": 2.5e-4}


def plant_inputs() -> st.SearchStrategy[tuple[str, bytes]]:
    change = st.dictionaries(st.sampled_from(_PLANT_KEYS) | st.text(min_size=1, max_size=6),
                             _numbers() | _wrong() | st.none(), min_size=1, max_size=4)

    def build(ch: dict) -> dict:
        d = dict(_TABLE1)
        for k, v in ch.items():
            if v is None:
                d.pop(k, None)
            else:
                d[k] = v
        return d

    plants = change.map(build)
    toml = plants.map(lambda d: (".toml", _safe_toml(d).encode()))
    js = plants.map(lambda d: (".json", json.dumps(d, allow_nan=True).encode()))
    return st.one_of(toml, toml, js, st.tuples(st.sampled_from([".toml", ".json"]), _garbage()))


# --- traces ---------------------------------------------------------------------------------------------------

_TRACE_OPS = ("quote", "field", "drop_column", "rename", "bom", "time_scale", "step_change", "truncate",
              "duplicate", "swap", "blank", "semicolon", "binary", "crlf", "long_line")


def _edit_trace(lines: list[str], ops: list[tuple]) -> bytes:
    lines = list(lines)
    prefix, crlf, tail = "", False, b""
    for op, where, text, factor in ops:
        n = len(lines)
        k = 1 + where % max(1, n - 1)
        if n < 2 and op not in ("bom", "binary", "crlf", "truncate"):
            continue  # a row edit needs a row (an earlier truncation may have left none)
        if op == "quote":
            lines[k] = '"' + lines[k]
        elif op == "field":
            cells = lines[k].split(",")
            cells[where % len(cells)] = text
            lines[k] = ",".join(cells)
        elif op == "drop_column":
            c = where % 5
            lines = [",".join(x for j, x in enumerate(row.split(",")) if j != c) for row in lines]
        elif op == "rename":
            cells = lines[0].split(",")
            cells[where % len(cells)] = text
            lines[0] = ",".join(cells)
        elif op == "bom":
            prefix = "\ufeff"
        elif op in ("time_scale", "step_change"):
            out = [lines[0]]
            for j, row in enumerate(lines[1:]):
                cells = row.split(",")
                try:
                    t = float(cells[0])
                except (ValueError, IndexError):
                    out.append(row)
                    continue
                if op == "time_scale":
                    t *= factor
                elif j >= k:
                    t += (j - k) * 0.5e-3
                cells[0] = repr(t)
                out.append(",".join(cells))
            lines = out
        elif op == "truncate":
            lines = lines[: where % (n + 1)]
        elif op == "duplicate":
            lines.insert(k, lines[k])
        elif op == "swap" and n > 2:
            j = 1 + (k % (n - 1))
            lines[k], lines[j] = lines[j], lines[k]
        elif op == "blank":
            lines.insert(k, "")
        elif op == "semicolon":
            lines = [row.replace(",", ";") for row in lines]
        elif op == "binary":
            tail = text.encode("utf-8", "surrogatepass") + b"\xff\xfe\x00"
        elif op == "crlf":
            crlf = True
        elif op == "long_line":
            lines[k] = lines[k] + "," + "9" * (1000 + where % 300_000)
    sep = "\r\n" if crlf else "\n"
    return (prefix + sep.join(lines) + sep).encode("utf-8", "surrogatepass") + tail


def _synthetic_trace(rows: list[tuple]) -> bytes:
    out = ["time_s,torque_nm,velocity_rad_s,position_rad,phase"]
    for k, (tau, v, x, phase) in enumerate(rows):
        out.append(f"{(k + 1) * 1e-3!r},{tau!r},{v!r},{x!r},{phase}")
    return ("\n".join(out) + "\n").encode()


def trace_inputs(base_lines: list[str]) -> st.SearchStrategy[tuple[bool, bytes]]:
    """(with the base result.json beside it, the CSV)."""
    from commissioning.method.excitation import (
        EXCITATION_PHASES,
        FRICTION_NEG,
        FRICTION_POS,
        NOISE,
    )

    cell = (st.text(max_size=8) | st.sampled_from(["", "nan", "inf", "-inf", "1e999", '"', "0x10", "1_0"])
            | st.floats(allow_nan=True, allow_infinity=True).map(repr))
    op = st.tuples(st.sampled_from(_TRACE_OPS), st.integers(0, 10**6), cell,
                   st.sampled_from([1e3, 1e-3, 1e6, 1.5, -1.0]))
    edited = st.lists(op, min_size=1, max_size=3).map(lambda ops: _edit_trace(base_lines, ops))
    num = st.floats(-1e3, 1e3) | st.sampled_from([0.0, 1e300, -1e300])
    phase = st.sampled_from([NOISE, FRICTION_POS, FRICTION_NEG, *EXCITATION_PHASES, "", "x"])
    synthetic = st.lists(st.tuples(num, num, num, phase), min_size=0, max_size=300).map(_synthetic_trace)
    return st.tuples(st.booleans(), st.one_of(edited, edited, synthetic))


# --- one example of each kind ---------------------------------------------------------------------------

class Campaign:
    """Runs examples, counts the exits, keeps the inputs of internal errors."""

    def __init__(self, work: Path, base: Path, plant_runs: int = 0):
        self.work = work
        self.base = base
        self.base_result = json.loads((base / "result.json").read_text())
        self.base_lines = (base / "trace.csv").read_text().splitlines()
        self.plant_runs = plant_runs
        self.exits: dict[str, Counter] = {k: Counter() for k in KINDS}
        self.internal: dict[str, list[str]] = {k: [] for k in KINDS}
        self.unexpected: dict[str, list[str]] = {k: [] for k in KINDS}
        self.accepted_not_run = 0
        self.n = 0

    def _case_dir(self) -> Path:
        self.n += 1
        d = self.work / f"case{self.n:05d}"
        d.mkdir()
        return d

    def record(self, kind: str, out: CliOutcome, keep: Path) -> CliOutcome:
        self.exits[kind][out.exit_code] += 1
        if out.internal:
            self.internal[kind].append(f"{keep}: exit {out.exit_code}: {out.line}")
        elif out.exit_code not in EXPECTED[kind]:
            self.unexpected[kind].append(f"{keep}: exit {out.exit_code}: {out.line}")
        else:
            _rmtree(keep)
        return out

    def result(self, payload: bytes) -> CliOutcome:
        d = self._case_dir()
        (d / "result.json").write_bytes(payload)
        out = invoke(["apply", d / "result.json", *_no_drive_bus(), "--no-simulate", "--yes",
                      "--out", d / "out"])
        return self.record("result", out, d)

    def config(self, payload: bytes) -> CliOutcome:
        d = self._case_dir()
        (d / "config.toml").write_bytes(payload)
        out = invoke(["--config", d / "config.toml", *_no_drive_bus(), "--no-simulate",
                      "--motor-inertia", str(JM), "--out", d / "out"])
        return self.record("config", out, d)

    def plant(self, payload: tuple[str, bytes]) -> CliOutcome:
        from sim.plant import PlantError, load_plant

        suffix, text = payload
        d = self._case_dir()
        path = d / f"plant{suffix}"
        path.write_bytes(text)
        try:
            load_plant(path)
            valid = True
        except PlantError:
            valid = False
        except Exception as exc:  # noqa: BLE001 - the reader itself failed: that is an internal error too
            return self.record("plant", CliOutcome(1, f"load_plant: {type(exc).__name__}: {exc}", True), d)
        if valid and self.plant_runs <= 0:
            self.accepted_not_run += 1
            self.exits["plant"]["accepted, not run"] += 1
            _rmtree(d)
            return CliOutcome(0, "", False)
        if valid:
            self.plant_runs -= 1
        out = invoke(["--plant", path, "--simulate", "--dry-run", "--out", d / "out"])
        if valid and not out.internal:  # a valid plant's run may end in any of the tool's exits
            self.exits["plant"][out.exit_code] += 1
            _rmtree(d)
            return out
        return self.record("plant", out, d)

    def trace(self, payload: tuple[bool, bytes]) -> CliOutcome:
        with_result, text = payload
        d = self._case_dir()
        folder = d / "run"
        folder.mkdir()
        (folder / "trace.csv").write_bytes(text)
        if with_result:
            (folder / "result.json").write_text((self.base / "result.json").read_text())
            args = ["analyze", folder]
        else:
            args = ["analyze", folder / "trace.csv", *BARE_LIMITS]
        out = invoke([*args, "--out", d / "out"])
        return self.record("trace", out, d)


def _rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def strategies(c: Campaign) -> dict[str, tuple[st.SearchStrategy, Callable[[Any], CliOutcome]]]:
    return {"result": (result_inputs(c.base_result), c.result), "config": (config_inputs(), c.config),
            "plant": (plant_inputs(), c.plant), "trace": (trace_inputs(c.base_lines), c.trace)}


def run_kind(c: Campaign, kind: str, examples: int, seed: int | None, derandomize: bool = False) -> None:
    """``examples`` hypothesis examples of one kind, none of them failing (counted in ``c``)."""
    strategy, run = strategies(c)[kind]

    @settings(max_examples=examples, deadline=None, database=None, derandomize=derandomize,
              suppress_health_check=list(HealthCheck), print_blob=False)
    @given(strategy)
    def case(payload):
        run(payload)

    if seed is not None and not derandomize:
        from hypothesis import seed as hseed

        case = hseed(seed)(case)
    case()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fuzz_inputs", description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=500, help="examples of each kind (default 500)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs", type=int, default=3, help="valid plants run in full (default 3)")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--keep", default=None, help="folder for the cases (default: a temporary one)")
    a = ap.parse_args(argv)
    work = Path(a.keep or tempfile.mkdtemp(prefix="fuzz-inputs-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    c = Campaign(work, base_run(work), plant_runs=a.runs)
    rows = []
    with no_drive_quickly():
        for kind in a.kinds.split(","):
            t = time.monotonic()
            before = sum(c.exits[kind].values())
            run_kind(c, kind, a.examples, a.seed)
            rows.append((kind, sum(c.exits[kind].values()) - before, time.monotonic() - t))
    print(f"python -m benchmarks.fuzz_inputs --examples {a.examples} --seed {a.seed} --runs {a.runs}: "
          f"{time.monotonic() - t0:.0f} s; cases kept in {work}")
    print()
    print("| input kind | examples | exits by code | internal errors | unexpected exits | wall s |")
    print("|---|---|---|---|---|---|")
    for kind, n, wall in rows:
        codes = ", ".join(f"{k}: {v}" for k, v in sorted(c.exits[kind].items(), key=lambda kv: str(kv[0])))
        print(f"| {kind} | {n} | {codes} | {len(c.internal[kind])} | {len(c.unexpected[kind])} | {wall:.0f} |")
    total = sum(len(v) for v in c.internal.values())
    for kind in KINDS:
        for line in c.internal[kind][:5] + c.unexpected[kind][:5]:
            print(f"  {kind}: {line}")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
