"""The output folder (commissioning.outputs) and the trace reader, on a synthetic result and trace.

No bus and no numerics here: the result dict follows the schema of ``Result.to_dict()``
(README.md, "The output folder and result.json"), built from the paper's rigid plant so the figures are plausible.
"""

from __future__ import annotations

import configparser
import csv
import json
import math
import os

import numpy as np
import pytest
from scipy import signal

from commissioning import outputs, trace_io
from commissioning.axis import Trace
from commissioning.errors import UsageError
from commissioning.method import Result
from commissioning.method.response import StepPrediction
from commissioning.verification import verify_step

TS = 1e-3
K, TP = 31.25, 0.0175


def _biquad(kind: str, omega: float, num_s, den_s) -> dict:
    b, a = signal.bilinear(num_s, den_s, fs=1 / TS)
    b, a = b / a[0], a / a[0]
    return {"kind": kind, "omega_rad_s": omega, "num_s": list(num_s), "den_s": list(den_s),
            "b0": b[0], "b1": b[1], "b2": b[2], "a1": a[1], "a2": a[2]}


def make_result(with_biquads: bool = True) -> dict:
    omega = np.logspace(-1, math.log10(math.pi / (5 * TS)), 201)
    h = K / (1j * omega * TP + 1)
    t = np.arange(0, 0.1, TS)
    kp, ti = 0.05, TP
    tc = ti / (K * kp)
    v = 200 * (1 - np.exp(-t / tc))
    quads = []
    if with_biquads:
        wr, wa, R, F = 200.0, 118.0, 2.28, 5.0
        quads = [_biquad("notch", wr, [1, wr / F, wr**2], [1, R * wr, wr**2]),
                 _biquad("peak", wa, [1, R * wa, wa**2], [1, wa / F, wa**2])]
    return {
        "schema": 1, "sample_time_s": TS,
        "limits": {"torque_nm": 10.0, "speed_rad_s": 300.0, "position_rad": 500.0,
                   "max_step_rad_s": 200.0, "motor_inertia_kg_m2": 2.8e-4},
        "options": {"paper_mode": False},
        "noise": {"velocity_peak_rad_s": 0.01, "velocity_rms_rad_s": 0.003},
        "friction": {"kf": 0.051, "kf_paper": 0.052, "kf_positive": 0.051, "kf_negative": 0.051,
                     "load_torque_nm": 0.0, "method": "onset"},
        "excitation": {"levels": [
            {"amplitude_nm": 10.0, "accel_bound_rad_s2": 17857.1, "t_tot": 1.6835, "alpha": 0.0100, "t_a": 0.0168},
            {"amplitude_nm": 5.0, "accel_bound_rad_s2": 8928.6, "t_tot": 1.7003, "alpha": 0.0198, "t_a": 0.0337}],
            "duration_s": 8.6},
        "frf": {"omega_rad_s": omega.tolist(), "hv_re": h.real.tolist(), "hv_im": h.imag.tolist(),
                "h1_re": h.real.tolist(), "h1_im": h.imag.tolist(), "h2_re": h.real.tolist(),
                "h2_im": h.imag.tolist(), "coherence": [1.0] * omega.size},
        "resonances": [{"omega_a": 118.0, "omega_r": 200.0, "R": 2.28, "F": 5.0}] if with_biquads else [],
        "biquads": quads,
        "model": {"k": K, "tp": TP},
        "pi": {"kp": kp, "ti": ti},
        "margins": {"gain_margin_db": 20.0, "phase_margin_deg": 80.0, "crossover_rad_s": 89.0,
                    "phase_crossover_rad_s": 900.0, "delay_s": 0.002},
        "prediction": {"step_rad_s": 200.0, "time_s": t.tolist(), "velocity_rad_s": v.tolist(),
                       "torque_nm": (10.0 * np.exp(-t / tc) + 200 / K * (1 - np.exp(-t / tc))).tolist(),
                       "time_constant_s": tc, "overshoot": 0.0, "peak_torque_nm": 10.0},
        "supervisor": {"acted": False, "events": []},
        "peaks": {"torque_nm": 10.0, "speed_rad_s": 192.0, "travel_rad": 5.2},
        "verification": None,
        "warnings": [],
    }


def make_trace(n: int = 500) -> Trace:
    tr = Trace()
    rng = np.random.default_rng(1)
    for k in range(n):
        phase = "noise" if k < 100 else ("friction" if k < 200 else "excitation")
        tr.time_s.append((k + 1) * TS)
        tr.torque_nm.append(0.0 if k < 100 else 0.01 * (k - 100))
        tr.velocity_rad_s.append(float(rng.normal(0, 3e-3)))
        tr.position_rad.append(1e-5 * k)
        tr.phase.append(phase)
    return tr


def _holds(written, given) -> bool:
    """Every key of ``given`` is in ``written`` with the same value (the file may add keys,
    null for the fields this synthetic result leaves out)."""
    if isinstance(given, dict):
        return isinstance(written, dict) and all(k in written and _holds(written[k], v) for k, v in given.items())
    if isinstance(given, list):
        return isinstance(written, list) and len(written) == len(given) and all(map(_holds, written, given))
    return written == given


def test_outputs_complete(tmp_path):
    result = make_result()
    trace = make_trace()
    written = outputs.write_outputs(tmp_path / "out", trace=trace, result=Result.from_dict(result))
    names = {p.name for p in written}
    assert names == {"trace.csv", "result.json", "frf.csv", "parameters.txt", "parameters.dcf",
                     "traces.png", "bode.png"}
    for p in written:
        assert p.stat().st_size > 0
    # result.json holds every figure given, and reads back to the same Result
    on_disk = json.loads((tmp_path / "out" / "result.json").read_text())
    assert _holds(on_disk, json.loads(json.dumps(result)))
    assert Result.from_dict(on_disk).to_dict() == on_disk
    # trace.csv: the columns of the issue, every sample
    with open(tmp_path / "out" / "trace.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time_s", "torque_nm", "velocity_rad_s", "position_rad", "phase", "cycle"]
    assert len(rows) == len(trace) + 1
    # frf.csv has the grid
    with open(tmp_path / "out" / "frf.csv") as fh:
        frf = list(csv.DictReader(fh))
    assert len(frf) == 201 and float(frf[0]["omega_rad_s"]) == pytest.approx(0.1)
    assert float(frf[0]["fit_mag_db"]) == pytest.approx(20 * math.log10(K), abs=0.01)
    # PNG signature
    for png in ("traces.png", "bode.png"):
        assert (tmp_path / "out" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_parameter_list_and_dcf_hold_the_tuned_values(tmp_path):
    result = make_result()
    outputs.write_outputs(tmp_path, result=Result.from_dict(result), plots=False)
    lines = [l.split() for l in (tmp_path / "parameters.txt").read_text().splitlines() if not l.startswith("#")]
    table = {l[0]: (l[1], float(l[2]), l[3]) for l in lines}
    assert table["0x2100:01"] == ("velocity_loop_Kp", 0.05, "Nm/(rad/s)")
    assert table["0x2100:02"][1] == TP
    assert table["0x2101:01"][1] == result["biquads"][0]["b0"]
    assert table["0x2102:05"][1] == result["biquads"][1]["a2"]
    assert [table[f"0x2103:0{s}"][1] for s in range(1, 6)] == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert table["0x1006:00"][1] == 1000
    # no set-point filter in the result: the drive's pass-through
    assert [table[f"0x2106:0{s}"][1] for s in range(1, 6)] == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert len(table) == 33

    import canopen

    od = canopen.import_od(str(tmp_path / "parameters.dcf"), 1)
    assert od[0x2100][1].value == 0.05
    assert od[0x2100][2].value == TP
    assert od[0x2101][4].value == result["biquads"][0]["a1"]
    assert od[0x1006].value == 1000
    dcf = configparser.RawConfigParser()
    dcf.optionxform = str
    dcf.read(tmp_path / "parameters.dcf")
    assert dcf.has_option("2100sub1", "ParameterValue")


def test_partial_outputs_after_a_failure(tmp_path):
    """Only a trace (a failure mid-experiment): trace.csv and its plot, nothing invented."""
    written = outputs.write_outputs(tmp_path, trace=make_trace(50),
                                    limits={"torque_nm": 10.0, "speed_rad_s": 300.0, "position_rad": 500.0})
    assert {p.name for p in written} == {"trace.csv", "traces.png"}


def test_verification_outputs(tmp_path):
    result = make_result(with_biquads=False)
    pred = StepPrediction.from_dict(result["prediction"])
    t = np.arange(0, 0.15, TS)
    sp = np.where(t > 0.02 + TS / 2, 200.0, 0.0)  # commanded during the cycle ending at t
    v = np.interp(t - 0.02, pred.time_s, pred.velocity_rad_s, left=0.0)
    tau = np.interp(t - 0.02, pred.time_s, pred.torque_nm, left=0.0)
    step = {"time_s": t.tolist(), "setpoint_rad_s": sp.tolist(), "velocity_rad_s": v.tolist(),
            "torque_nm": tau.tolist()}
    typed = Result.from_dict(result)
    typed.verification = verify_step(step, pred, TS, 10.0)
    assert typed.verification.passed
    written = outputs.write_outputs(tmp_path, result=typed, step=step, step_onset_s=0.019)
    assert {"verification.png", "verification.csv", "result.json"} <= {p.name for p in written}


def test_output_folder_not_writable(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(outputs.OutputError, match="cannot create the output folder"):
        outputs.write_outputs(blocker / "sub", trace=make_trace(5), plots=False)


# --- read_trace ---------------------------------------------------------------------------

def test_read_trace_round_trip_folder_and_csv(tmp_path):
    trace = make_trace()
    result = make_result()
    outputs.write_outputs(tmp_path, trace=trace, result=Result.from_dict(result), plots=False)
    back, earlier = trace_io.read_trace(tmp_path)
    assert _holds(earlier["pi"], result["pi"])
    assert back.phase == trace.phase
    assert back.torque_nm == trace.torque_nm  # exact: analyze must see what the run saw
    assert back.velocity_rad_s == trace.velocity_rad_s and back.time_s == trace.time_s
    only, none = trace_io.read_trace(tmp_path / "trace.csv")
    assert none is None and len(only) == len(trace)
    assert trace_io.sample_time_of(only) == TS


def test_read_trace_extra_columns_any_order_no_phase(tmp_path):
    p = tmp_path / "other.csv"
    p.write_text("velocity_rad_s,extra,time_s,position_rad,torque_nm\n1,x,0.001,0,0.5\n2,y,0.002,0,0.5\n")
    tr, _ = trace_io.read_trace(p)
    assert tr.velocity_rad_s == [1.0, 2.0] and tr.torque_nm == [0.5, 0.5] and tr.phase == ["", ""]


@pytest.mark.parametrize("text,message", [
    ("time_s,torque_nm,velocity_rad_s\n0.001,0,0\n", "lacks the column position_rad"),
    ("time_s,velocity_rad_s\n0.001,0\n", "lacks the columns torque_nm, position_rad"),
    ("time_s,torque_nm,velocity_rad_s,position_rad,phase\n0.001,0,0,0,a\n0.002,abc,0,0,a\n",
     "line 3: torque_nm is not a number: 'abc'"),
    ("time_s,torque_nm,velocity_rad_s,position_rad,phase\n0.001,0,0,0,a\n0.002,0,nan,0,a\n",
     "line 3: velocity_rad_s is not finite"),
    ("time_s,torque_nm,velocity_rad_s,position_rad,phase\n0.001,0,0,0,a\n0.002,0,0\n", "line 3: 3 fields"),
    ("time_s,torque_nm,velocity_rad_s,position_rad,phase\n0.001,0,0,0,a\n", "holds 1 sample"),
    ("time_s,torque_nm,velocity_rad_s,position_rad\n0.002,0,0,0\n0.001,0,0,0\n", "time_s does not increase"),
    ("", "is empty"),
])
def test_read_trace_bad_files(tmp_path, text, message):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(UsageError) as info:
        trace_io.read_trace(p)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_read_trace_missing_and_binary(tmp_path):
    with pytest.raises(UsageError, match="no trace file or output folder"):
        trace_io.read_trace(tmp_path / "nothing")
    with pytest.raises(UsageError, match="without trace.csv"):
        trace_io.read_trace(tmp_path)
    p = tmp_path / "bin.csv"
    p.write_bytes(b"\xff\xfe\x00\x01" * 10)
    with pytest.raises(UsageError):
        trace_io.read_trace(p)


def _png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_worker_draws_the_figures_in_its_own_process(tmp_path):
    """The figures of a lockstep run: drawn by the worker process, all on disk when
    write_outputs returns."""
    worker = outputs.PlotWorker()
    assert worker._proc is not None and worker._proc.poll() is None
    trace = make_trace()
    outputs.submit_plots(worker, tmp_path, trace=trace, limits={"torque_nm": 1.0})
    written = outputs.write_outputs(tmp_path, trace=trace, result=Result.from_dict(make_result()),
                                    plotter=worker)
    assert {"traces.png", "bode.png"} <= {p.name for p in written}
    assert _png(tmp_path / "traces.png") and _png(tmp_path / "bode.png")
    assert set(worker.drawn_by_worker) == {tmp_path / "traces.png", tmp_path / "bode.png"}


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="process priorities are a POSIX thing")
def test_the_plot_worker_yields_the_cores_to_the_run():
    """The worker lowers its own priority (os.nice) before it imports matplotlib: its work is
    not on the run's critical path, the cycles and the analysis are."""
    import time

    from commissioning.plots import WORKER_NICENESS

    mine = os.getpriority(os.PRIO_PROCESS, 0)
    worker = outputs.PlotWorker()
    try:
        deadline = time.monotonic() + 10.0
        while os.getpriority(os.PRIO_PROCESS, worker._proc.pid) == mine and time.monotonic() < deadline:
            time.sleep(0.01)
        assert os.getpriority(os.PRIO_PROCESS, worker._proc.pid) == min(mine + WORKER_NICENESS, 19)
    finally:
        worker.close()


def test_a_dead_plot_worker_still_gives_every_figure(tmp_path):
    """The worker killed before it drew: the figures are drawn in the tool's process instead."""
    worker = outputs.PlotWorker()
    worker._proc.kill()
    worker._proc.wait()
    trace = make_trace()
    written = outputs.write_outputs(tmp_path, trace=trace, result=Result.from_dict(make_result()),
                                    plotter=worker)
    assert {"traces.png", "bode.png"} <= {p.name for p in written}
    assert _png(tmp_path / "traces.png") and _png(tmp_path / "bode.png")
    assert worker.drawn_by_worker == []
