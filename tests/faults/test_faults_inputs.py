"""Hostile but honest inputs (issue 16): every file the tool reads answers with exit 2 and one line.

``commission apply`` checks the whole result.json before the drive is touched: each refused
case leaves the drive's tuning objects as they were and nothing stored, read afterwards by a
separate SDO client (the campaign's :class:`Rig`). The traces, config files and plant files
of the issue (a quote at the start of a line, a BOM, a step that changes after row 4000, a
time column in ms, 5000 nested arrays, ``n-steps = 1e12``, ``Jm = 1e6``, ``noise = 1e308``)
each get their one line naming the field or the line.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from campaign import JM
from tests.support.cli import one_line_error
from click.testing import CliRunner

from commissioning.cli import main
from commissioning.trace_io import read_trace

LIMITS = ["--torque-limit", "10", "--speed-limit", "300", "--position-limit", "500", "--max-step", "200",
          "--motor-inertia", str(JM)]


@pytest.fixture
def base(heavy_run) -> Path:
    """A real output folder (conftest's ``heavy_run``: a result with one filter, and its trace)."""
    return heavy_run


def _invoke(args: list) -> object:
    return CliRunner().invoke(main, [str(a) for a in args])


def _set(path: str, value):
    def edit(d: dict) -> None:
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        for p in parents:
            d = d[p]
        d[last] = value
    return edit


def _scale(path: str, factor: float):
    def edit(d: dict) -> None:
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        for p in parents:
            d = d[p]
        d[last] *= factor
    return edit


def _edit_kp_text(text: str) -> str:  # a JSON NaN token (Python's json writes and reads it)
    d = json.loads(text)
    d["pi"]["kp"] = float("nan")
    return json.dumps(d)


# (case, edit of the dict or of the text, fragment of the one-line message)
APPLY_CASES = [
    ("kp 1e9", _set("pi.kp", 1e9), "pi.kp = 1e+09 is out of range"),
    ("kp true", _set("pi.kp", True), "pi.kp = true is not a number"),
    ("kp string", _set("pi.kp", "0.05"), "pi.kp = '0.05' is not a number"),
    ("kp NaN", _edit_kp_text, "pi.kp = nan is not finite"),
    ("kp negative", _set("pi.kp", -0.05), "pi.kp = -0.05 is out of range"),
    ("kp 3x: the recomputed margins", _scale("pi.kp", 3.0), "gain margin"),
    ("kp 10x: the recomputed margins", _scale("pi.kp", 10.0), "recomputed"),
    ("ti string", _set("pi.ti", "0.1"), "pi.ti"),
    ("sample time string", _set("sample_time_s", "0.001"), "sample_time_s = '0.001' is not a number"),
    ("max step string", _set("limits.max_step_rad_s", "200"), "limits.max_step_rad_s"),
    ("schema 99", _set("schema", 99), "schema = 99 is not supported"),
    ("biquad b0 1e9", _set("biquads.0.b0", 1e9), "biquads[0].b0 = 1e+09 is out of range"),
    ("biquad a2 1.5", _set("biquads.0.a2", 1.5), "biquads[0] is unstable"),
    ("biquad b0 doubled", _scale("biquads.0.b0", 2.0), "biquads[0] has a static gain"),
    ("set-point biquad a2 1.5", _set("setpoint_filter.biquads.0.a2", 1.5), "setpoint_filter.biquads[0] is unstable"),
    ("set-point biquad b0 doubled", _scale("setpoint_filter.biquads.0.b0", 2.0),
     "setpoint_filter.biquads[0] has a static gain"),
    ("disturbance pushing", _set("disturbance.offset_nm", 5.0), "disturbance.offset_nm = 5 is out of range"),
    ("disturbance too fast", _set("disturbance.speed_rad_s", 1e4), "disturbance.speed_rad_s = 10000 is out of range"),
    ("set-point biquad a2 1.2", _set("setpoint_filter.biquads.0.a2", 1.2), "setpoint_filter.biquads[0] is unstable"),
    ("set-point lag a string", _set("setpoint_filter.lag_s", "x"), "setpoint_filter.lag_s = 'x' is not a number"),
    ("seven biquads", lambda d: d.__setitem__("biquads", (d["biquads"] * 7)[:7]), "biquads has 7 filters; the drive has 4"),
    ("no prediction", lambda d: d.pop("prediction"), "prediction is missing"),
    ("prediction step 1e6", _set("prediction.step_rad_s", 1e6), "prediction.step_rad_s = 1e+06 is out of range"),
    ("prediction time empty", _set("prediction.time_s", []), "prediction.time_s has 0 values"),
    ("no frf", lambda d: d.pop("frf"), "frf is missing"),
    ("frf string", _set("frf.hv_re.3", "x"), "frf.hv_re[3]"),
    ("identity string", _set("drive.identity.vendor_id", "0xCAF"), "drive.identity.vendor_id"),
    ("nested 100000 deep", lambda text: "[" * 100_000 + "]" * 100_000, "nested too deeply"),
]


@pytest.mark.parametrize("case,edit,fragment", APPLY_CASES, ids=[c[0] for c in APPLY_CASES])
def test_apply_refuses_a_bad_result_before_touching_the_drive(base, rig_factory, tmp_path, case, edit, fragment):
    text = (base / "result.json").read_text()
    if edit in (_edit_kp_text,) or case.startswith("nested"):
        text = edit(text)
    else:
        d = json.loads(text)
        edit(d)
        text = json.dumps(d)
    folder = tmp_path / "edited"
    folder.mkdir()
    (folder / "result.json").write_text(text)
    rig = rig_factory("elastic")
    r = CliRunner().invoke(main, ["apply", str(folder), *rig.bus_args(), "--yes"])
    line = one_line_error(r, 2)
    assert fragment in line, line
    assert "result.json" in line
    rig.assert_untouched(rig.check())
    assert not rig.out.exists() or not any(rig.out.iterdir()), "apply wrote outputs for a refused result"


def test_the_unedited_result_is_applied(base, rig_factory):
    """The control: the same file, unedited, goes into the same rig (written, verified, stored)."""
    from benchmarks.plants import by_name

    result = json.loads((base / "result.json").read_text())
    rig = rig_factory(by_name("heavy").plant.to_dict())
    r = CliRunner().invoke(main, ["apply", str(base), *rig.bus_args(), "--yes"])
    assert r.exit_code == 0, r.output
    report = rig.check()
    assert report.tuning[(0x2100, 1)] == pytest.approx(result["pi"]["kp"], rel=1e-12)
    assert report.tuning[(0x2101, 1)] == pytest.approx(result["biquads"][0]["b0"], rel=1e-12)
    assert report.stored
    applied = json.loads((rig.out / "result.json").read_text())
    assert applied["margins"]["gain_margin_db"] == pytest.approx(result["margins"]["gain_margin_db"], abs=1.5)


def test_recomputed_margins_match_the_run_s_own(base):
    """Recomputed from the file's FRF (and its model above the grid), the margins are the run's."""
    from commissioning.result_check import check_result, recomputed_margins

    d = json.loads((base / "result.json").read_text())
    check_result(d)
    m = recomputed_margins(d)
    assert m.gain_margin_db == pytest.approx(d["margins"]["gain_margin_db"], abs=1.0)
    assert m.phase_margin_deg == pytest.approx(d["margins"]["phase_margin_deg"], abs=1.0)


def test_a_newer_result_with_unknown_fields_is_accepted(base):
    from commissioning.result_check import check_result

    d = json.loads((base / "result.json").read_text())
    d["setpoint_filter"] = {"kind": "zv", "delay_s": 0.01}
    d["pi"]["rule"] = "stiffness"
    d["model"]["inertia_kg_m2"] = 1e-3
    check_result(d)


# --- traces --------------------------------------------------------------------------------------

def _copy_with_trace(base: Path, tmp_path: Path, edit, with_result: bool = True) -> Path:
    folder = tmp_path / "run"
    folder.mkdir()
    lines = (base / "trace.csv").read_text().splitlines(keepends=True)
    (folder / "trace.csv").write_text(edit(lines), encoding="utf-8")
    if with_result:
        shutil.copy(base / "result.json", folder / "result.json")
    return folder


def _times(lines: list[str], fn) -> str:
    out = [lines[0]]
    for k, line in enumerate(lines[1:]):
        cells = line.split(",")
        cells[0] = repr(fn(k, float(cells[0])))
        out.append(",".join(cells))
    return "".join(out)


TRACE_CASES = [
    ("a quote at the start of line 101", lambda ls: "".join(ls[:100]) + '"' + "".join(ls[100:]), True,
     "trace.csv line 101: not valid CSV"),
    ("1 ms, then 1.5 ms after row 4000", lambda ls: _times(ls, lambda k, t: (k + 1) * 1e-3 if k < 4000
                                                          else 4.0 + (k - 3999) * 1.5e-3), True,
     "trace.csv line 4002: time_s steps by 0.0015 s after 3999 steps of 0.001 s"),
    ("the same, a bare CSV", lambda ls: _times(ls, lambda k, t: (k + 1) * 1e-3 if k < 4000
                                               else 4.0 + (k - 3999) * 1.5e-3), False, "line 4002"),
    ("a time column in ms", lambda ls: _times(ls, lambda k, t: t * 1e3), True, "is the time column in ms?"),
    ("a time column in ms, a bare CSV", lambda ls: _times(ls, lambda k, t: t * 1e3), False,
     "is the time column in ms?"),
    ("2 ms steps, the result says 1 ms", lambda ls: _times(ls, lambda k, t: 2 * t), True,
     "the earlier result.json says the sample time is 0.001 s"),
    ("a 200 000 character line", lambda ls: "".join(ls[:50]) + "9" * 200_000 + "\n" + "".join(ls[50:]), True,
     "line 51"),
]


@pytest.mark.parametrize("case,edit,with_result,fragment", TRACE_CASES, ids=[c[0] for c in TRACE_CASES])
def test_analyze_refuses_a_bad_trace(base, tmp_path, case, edit, with_result, fragment):
    folder = _copy_with_trace(base, tmp_path, edit, with_result)
    path = folder if with_result else folder / "trace.csv"
    r = _invoke(["analyze", path, "--out", tmp_path / "out", *([] if with_result else LIMITS)])
    assert fragment in one_line_error(r, 2)


def test_a_trace_at_the_longest_cycle_the_tool_runs_at_is_read_as_seconds(base, tmp_path):
    """--sample-time takes up to 0.1 s, so a trace of 60 ms cycles is one the tool could have
    recorded: its time column is read as seconds, not refused as one in ms (it was, above 0.05 s)."""
    folder = _copy_with_trace(base, tmp_path, lambda ls: _times(ls, lambda k, t: (k + 1) * 0.06),
                              with_result=False)
    trace, _ = read_trace(folder / "trace.csv")
    assert float(np.median(np.diff(trace.time_s))) == pytest.approx(0.06)


def test_a_trace_with_a_byte_order_mark_is_read(base, tmp_path):
    """Saved by a spreadsheet on Windows: the BOM is not part of the first column's name."""
    folder = _copy_with_trace(base, tmp_path, lambda ls: "\ufeff" + "".join(ls))
    r = _invoke(["analyze", folder, "--out", tmp_path / "out"])
    assert r.exit_code == 0, r.output
    assert "Reproduced" in r.output


@pytest.mark.parametrize("edit,fragment", [
    (_set("pi.kp", "0.05"), "pi.kp = '0.05' is not a number"),
    (_set("sample_time_s", "0.001"), "sample_time_s"),
    (_set("limits.torque_nm", -1), "limits.torque_nm = -1 is out of range"),
    (_set("schema", 99), "schema = 99"),
])
def test_analyze_refuses_a_bad_earlier_result(base, tmp_path, edit, fragment):
    folder = _copy_with_trace(base, tmp_path, lambda ls: "".join(ls), with_result=False)
    d = json.loads((base / "result.json").read_text())
    edit(d)
    (folder / "result.json").write_text(json.dumps(d))
    assert fragment in one_line_error(_invoke(["analyze", folder, "--out", tmp_path / "out"]), 2)


def test_analyze_takes_a_refused_run_s_result_without_gains(base, tmp_path):
    """A refusal's result.json (no pi, no model) still gives the limits and the options."""
    folder = _copy_with_trace(base, tmp_path, lambda ls: "".join(ls), with_result=False)
    d = json.loads((base / "result.json").read_text())
    for key in ("pi", "model", "biquads", "prediction", "margins", "frf"):
        d.pop(key)
    (folder / "result.json").write_text(json.dumps(d))
    r = _invoke(["analyze", folder, "--out", tmp_path / "out"])
    assert r.exit_code == 0, r.output


# --- config files and options -----------------------------------------------------------------------

NO_DRIVE = ["--interface", "virtual", "--channel", "inputs-nodrive", "--motor-inertia", str(JM)]


@pytest.mark.parametrize("text,fragment", [
    ("[tuning]\nn-steps = 1000000000000\n", "n_steps = 1000000000000 is out of range (at most 1000000)"),
    ("[tuning]\nn-grid = 100000000\n", "n_grid = 100000000 is out of range"),
    ("[tuning]\nn-steps = 100000\nhold-samples = 100\n", "n_steps x hold_samples = 10000000"),
    ("[tuning]\nmax-rest-s = 1e9\n", "max_rest_s = 1e+09 s is out of range"),
    ("a = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
    ("tpdo-timeout = 1e300\n", "--tpdo-timeout 1e+300 s is out of range"),
    ("sample-time = 10.0\n", "--sample-time 10 s is out of range"),
    ("bitrate = 100000000000000000000\n", "--bitrate must be in"),
    ('out = ""\n', "must be a path string"),
])
def test_config_file_out_of_bounds(tmp_path, text, fragment):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    r = _invoke(["--config", cfg, *NO_DRIVE, "--out", tmp_path / "out"])
    assert fragment in one_line_error(r, 2)


def test_motor_inertia_out_of_bounds(tmp_path):
    r = _invoke(["--interface", "virtual", "--channel", "inputs-nodrive", "--motor-inertia", "1e6",
                 "--out", tmp_path / "out"])
    assert "--motor-inertia 1e+06 kg m^2 is out of range" in one_line_error(r, 2)


def test_an_excitation_plan_too_long_is_refused_before_any_torque(tmp_path):
    """A 5 kg m^2 motor on a 10 Nm drive: a move of 630 s, refused with the figure."""
    r = _invoke(["--plant", "rigid", "--motor-inertia", "5", "--out", tmp_path / "out", "--yes"])
    line = one_line_error(r, 2)
    assert "the excitation plan needs 629.9 s for one move" in line


# --- plant files ----------------------------------------------------------------------------------------
GOOD_PLANT = "Jm = 2.8e-4\nJL = 0.007\nKf = 0.05\nBm = 0.032\ni = 5.0\nte = 2.5e-4\n"


@pytest.mark.parametrize("name,text,fragment", [
    ("jm.toml", GOOD_PLANT.replace("Jm = 2.8e-4", "Jm = 1e6"), "plant key 'Jm' = 1e+06 is out of range"),
    ("noise.toml", GOOD_PLANT + "noise = 1e308\n", "plant key 'noise' = 1e+308 is out of range"),
    ("te.toml", GOOD_PLANT.replace("te = 2.5e-4", "te = 1e-300"), "plant key 'te' = 1e-300 is out of range"),
    ("deep.toml", "a = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
    ("deep.json", "[" * 100_000, "nested too deeply"),
])
def test_plant_file_out_of_bounds(tmp_path, name, text, fragment):
    path = tmp_path / name
    path.write_text(text)
    r = _invoke(["--plant", path, "--out", tmp_path / "out", "--yes"])
    assert fragment in one_line_error(r, 2)


def test_a_torque_sample_of_3e18_nm_is_an_identification_error(base, tmp_path):
    """Found by ``benchmarks.fuzz_inputs`` (seed 1, case 2310): one friction sample's torque
    2.85e18 Nm left the FRF zero at the lowest frequencies, and the fit took log10(0) (exit 1)."""
    def edit(lines: list[str]) -> str:
        cells = lines[853].split(",")
        assert cells[4].strip() == "friction-", cells
        cells[1] = "2.853584675194482e+18"
        lines = list(lines)
        lines[853] = ",".join(cells)
        return "".join(lines)

    folder = _copy_with_trace(base, tmp_path, edit, with_result=False)
    r = _invoke(["analyze", folder / "trace.csv", "--out", tmp_path / "out", *LIMITS])
    assert "no static gain to fit" in one_line_error(r, 8)
