"""The CLI on an axis that cannot make the requested step (issue 12): refused before anything
is written, the estimates kept; without --max-step the step is what the axis can make.

Runs ``commission`` against the built-in simulated drive (its own private virtual bus)."""

from __future__ import annotations

import json
import re
import uuid

from click.testing import CliRunner

from commissioning.cli import main

#: k = 1/Bm = 5 rad/s/Nm: within 10 Nm the axis holds at most 5 (10 - 0.1) = 49.5 rad/s
WEAK = "Jm = 3e-4\nJL = 0.0075\nKf = 0.1\nBm = 0.2\ni = 5.0\nte = 2.5e-4\nnoise = 3e-3\n"
#: Jtot 0.031 kg m^2 (31 Jm), tp 1 s: a 200 rad/s step, held over its verification window
#: (about 7 s), needs some 1300 rad of travel
HEAVY_LONG = "Jm = 1e-3\nJL = 0.75\ni = 5\nKf = 0.1\nBm = 0.031\nte = 2.5e-4\nnoise = 3e-3\n"


def _run(tmp_path, *extra, plant_text=WEAK):
    plant = tmp_path / "weak.toml"
    plant.write_text(plant_text)
    out = tmp_path / "o"
    args = ["--simulate", "--plant", plant, "--yes", "--out", out,
            "--channel", f"axes-{uuid.uuid4().hex[:8]}", *extra]
    return CliRunner().invoke(main, [str(a) for a in args]), out


def test_an_impossible_step_is_refused_with_the_figure_and_keeps_what_was_learned(tmp_path):
    r, out = _run(tmp_path, "--max-step", "200")
    assert r.exit_code == 8, r.output  # identification failed, as before
    errors = [line for line in r.stderr.splitlines() if line.startswith("commission: error:")]
    assert len(errors) == 1 and "200 rad/s step is beyond what the axis can make" in errors[0]
    assert "holds at most 49" in errors[0]
    assert "give --max-step 39.6 or less" in errors[0] and "rad of the 500 rad travel limit" in errors[0]
    assert "Written" not in r.output  # refused before anything reached the drive
    data = json.loads((out / "result.json").read_text())
    assert data["refusal"]["reason"].startswith("a 200 rad/s step is beyond")
    assert data["refusal"]["exit_code"] == 8
    assert abs(data["model"]["k"] - 5.0) < 0.1 and data["friction"]["kf"] > 0
    for name in ("frf.csv", "bode.png", "traces.png", "trace.csv"):
        assert (out / name).stat().st_size > 0, name
    # no parameters of a refused result, and apply will not take it
    assert not (out / "parameters.txt").exists() and not (out / "parameters.dcf").exists()
    a = CliRunner().invoke(main, ["apply", str(out), "--simulate", "--yes",
                                  "--channel", f"axes-{uuid.uuid4().hex[:8]}"])
    assert a.exit_code == 2 and "refused" in a.output + a.stderr


def test_without_max_step_the_step_is_what_the_axis_can_make(tmp_path):
    r, out = _run(tmp_path)
    assert r.exit_code == 0, r.output
    data = json.loads((out / "result.json").read_text())
    req = data["request"]
    assert not req["given"] and req["step_rad_s"] == data["limits"]["max_step_rad_s"]
    assert 0.75 * 49.5 < req["step_rad_s"] <= 0.8 * req["torque_bound_rad_s"]
    assert data["verification"]["passed"], data["verification"]["reason"]


def test_a_step_beyond_the_travel_is_refused_with_the_figure_and_keeps_what_was_learned(tmp_path):
    r, out = _run(tmp_path, "--max-step", "200", plant_text=HEAVY_LONG)
    assert r.exit_code == 8, r.output
    errors = [line for line in r.stderr.splitlines() if line.startswith("commission: error:")]
    assert len(errors) == 1, r.stderr
    m = re.search(r"a 200 rad/s step needs ([\d.]+) rad of travel .* beyond the 500 rad travel limit; "
                  r"give --max-step ([\d.]+) or less", errors[0])
    assert m and float(m.group(1)) > 500.0 and float(m.group(2)) < 200.0, errors[0]
    assert "Written" not in r.output
    data = json.loads((out / "result.json").read_text())
    assert data["refusal"]["exit_code"] == 8 and "rad of travel" in data["refusal"]["reason"]
    assert abs(data["model"]["jtot_kg_m2"] / 0.031 - 1.0) < 0.02
    for name in ("frf.csv", "bode.png", "traces.png", "trace.csv"):
        assert (out / name).stat().st_size > 0, name
    assert not (out / "parameters.txt").exists()
