"""Bad input to `commission`: exit code 2 and one clear line on stderr, before any bus is opened.

These need neither the bus bridge nor the simulated drive: every check here happens while the
options are read. (Limits looser than the drive's need a drive: tests/test_cli_end_to_end.py.)
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from commissioning.cli import main
from commissioning.config import (
    Settings,
    build_settings,
    load_config_file,
    resolve_limits,
)
from commissioning.errors import UsageError
from tests.support.cli import one_line_error


def _invoke(args):
    return CliRunner().invoke(main, args)


def _refused(result) -> str:
    """Usage (exit 2), and the reason is the one line on stderr."""
    return one_line_error(result, 2, alone=True)


@pytest.mark.parametrize("option", ["--torque-limit", "--speed-limit", "--position-limit",
                                    "--motor-inertia", "--sample-time", "--max-step", "--tpdo-timeout"])
@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "-inf"])
def test_limits_must_be_positive_finite(option, value):
    line = _refused(_invoke([option, value]))
    assert option in line and "positive finite" in line


def test_not_a_number():
    line = _refused(_invoke(["--torque-limit", "ten"]))
    assert "--torque-limit" in line and "ten" in line


def test_max_step_above_speed_limit():
    line = _refused(_invoke(["--speed-limit", "100", "--max-step", "150"]))
    assert "--max-step 150 rad/s is above --speed-limit 100 rad/s" in line


@pytest.mark.parametrize("args,fragment", [
    (["--bogus"], "No such option"),
    (["--node-id", "0"], "--node-id"),
    (["--node-id", "128"], "--node-id"),
    (["--pacing", "sometimes"], "--pacing"),
    (["--yes", "--dry-run"], "contradict"),
    (["--simulate", "--interface", "socketcan"], "--simulate"),
    (["analyze"], "Missing argument"),
    (["apply"], "Missing argument"),
])
def test_bad_options(args, fragment):
    assert fragment in _refused(_invoke(args))


def test_bad_plant(tmp_path):
    bad = tmp_path / "plant.toml"
    bad.write_text("Jm = -1\n")
    assert "--plant" in _refused(_invoke(["--plant", str(bad), "--out", str(tmp_path / "o")]))


def test_help_and_version():
    r = _invoke(["--help"])
    assert r.exit_code == 0 and "analyze" in r.output and "apply" in r.output
    r = _invoke(["run", "--help"])
    assert r.exit_code == 0 and "--torque-limit" in r.output and "--max-step" in r.output
    r = _invoke(["--version"])
    assert r.exit_code == 0 and "0.1.0" in r.output


def test_debug_shows_the_traceback():
    r = _invoke(["--torque-limit", "-1", "--debug"])
    assert r.exit_code == 2 and "Traceback" in r.stderr and "commission: error:" in r.stderr


# --- config file ------------------------------------------------------------------------------

@pytest.mark.parametrize("text,fragment", [
    ("torque-limit = \n", "not valid TOML"),
    ("torque-limits = 5\n", "unknown option 'torque-limits'"),
    ("torque-limit = 'five'\n", "must be a number"),
    ("node-id = 1.5\n", "must be an integer"),
    ("yes = 1\n", "must be true or false"),
    ("torque-limit = -3.0\n", "--torque-limit must be a positive finite"),
    ("speed-limit = 100\nmax-step = 200\n", "is above --speed-limit"),
    ("tuning = 3\n", "must be a table"),
])
def test_bad_config_file(tmp_path, text, fragment):
    cfg = tmp_path / "machine.toml"
    cfg.write_text(text)
    assert fragment in _refused(_invoke(["--config", str(cfg)]))


def test_missing_config_file(tmp_path):
    assert "cannot read config file" in _refused(_invoke(["--config", str(tmp_path / "none.toml")]))


def test_config_precedence(tmp_path):
    cfg = tmp_path / "machine.toml"
    cfg.write_text('torque-limit = 5.0\nspeed_limit = 200\nnode-id = 3\nyes = true\nout = "o"\n'
                   'channel = "can0"\n[tuning]\npaper-mode = true\n')
    s = build_settings({"torque_limit": 4.0, "speed_limit": None, "yes": False, "node_id": None}, cfg)
    assert s.torque_limit == 4.0  # the command line wins
    assert s.speed_limit == 200.0 and isinstance(s.speed_limit, float)
    assert s.node_id == 3 and s.yes is True and s.out == Path("o")
    assert s.tuning == {"paper_mode": True}
    assert not s.simulated  # a channel was given: a real bus
    assert load_config_file(cfg)["channel"] == "can0"


def test_simulated_by_default():
    assert Settings().simulated
    assert not Settings(channel="vcan0").simulated
    assert Settings(channel="x", simulate=True).simulated


class _DriveLimits:
    def __init__(self, torque_nm=10.0, speed_rad_s=300.0, position_min_rad=-500.0, position_max_rad=500.0):
        self.torque_nm, self.speed_rad_s = torque_nm, speed_rad_s
        self.position_min_rad, self.position_max_rad = position_min_rad, position_max_rad


def test_resolve_limits_against_the_drive():
    lim = resolve_limits(Settings(), _DriveLimits(), plant_motor_inertia=2.8e-4)
    assert (lim.torque_nm, lim.speed_rad_s, lim.position_rad) == (10.0, 300.0, 500.0)
    # --max-step not given: the analysis sizes it for the axis (commissioning.method.request)
    assert lim.max_step_rad_s is None and lim.motor_inertia_kg_m2 == 2.8e-4
    lim = resolve_limits(Settings(torque_limit=5.0, position_limit=20.0, max_step=100.0,
                                  motor_inertia=1e-3), _DriveLimits())
    assert (lim.torque_nm, lim.position_rad, lim.max_step_rad_s, lim.motor_inertia_kg_m2) == (5.0, 20.0, 100.0, 1e-3)
    for settings, fragment in [
        (Settings(torque_limit=11.0, motor_inertia=1e-3), "--torque-limit 11 Nm is looser than the drive's"),
        (Settings(speed_limit=400.0, motor_inertia=1e-3), "--speed-limit 400 rad/s is looser"),
        (Settings(position_limit=600.0, motor_inertia=1e-3), "--position-limit 600 rad is looser"),
        (Settings(), "--motor-inertia is required for a real drive"),
    ]:
        with pytest.raises(UsageError, match=fragment):
            resolve_limits(settings, _DriveLimits())
    with pytest.raises(UsageError, match="give --position-limit"):
        resolve_limits(Settings(motor_inertia=1e-3), _DriveLimits(position_min_rad=0.0, position_max_rad=0.0))


# --- analyze: bad trace files through the command line ---------------------------------------

@pytest.mark.parametrize("text,fragment", [
    ("time_s,torque_nm,velocity_rad_s\n0.001,0,0\n", "lacks the column position_rad"),
    ("time_s,torque_nm,velocity_rad_s,position_rad,phase\n0.001,0,0,0,a\n0.002,x,0,0,a\n",
     "line 3: torque_nm is not a number"),
])
def test_analyze_bad_trace_file(tmp_path, text, fragment):
    p = tmp_path / "trace.csv"
    p.write_text(text)
    assert fragment in _refused(_invoke(["analyze", str(p), "--out", str(tmp_path / "o")]))


def test_analyze_missing_path(tmp_path):
    assert "no trace file or output folder" in _refused(_invoke(["analyze", str(tmp_path / "none")]))


def test_apply_without_a_result(tmp_path):
    assert "no result.json" in _refused(_invoke(["apply", str(tmp_path)]))
    (tmp_path / "result.json").write_text("{not json")
    assert "cannot read" in _refused(_invoke(["apply", str(tmp_path)]))
    (tmp_path / "result.json").write_text('{"schema": 1}')
    assert "not a commissioning result" in _refused(_invoke(["apply", str(tmp_path)]))


def test_no_such_can_channel(tmp_path):
    """A bus that cannot be opened: exit 4 (BusError), one line."""
    r = _invoke(["--interface", "socketcan", "--channel", "nosuchcan7", "--motor-inertia", "1e-3",
                 "--position-limit", "10", "--out", str(tmp_path / "o")])
    assert "cannot open the CAN bus" in one_line_error(r, 4, alone=True)


def test_tuning_options_from_an_earlier_result_overridden():
    from commissioning.config import tuning_options

    o = tuning_options(Settings(tuning={"n_grid": 100}), base={"n_steps": 500, "n_grid": 200})
    assert (o.n_steps, o.n_grid, o.paper_mode) == (500, 100, False)
    assert tuning_options(Settings(paper_mode=True), base={"n_steps": 500}).paper_mode is True
    with pytest.raises(UsageError, match="unknown option 'bogus'"):
        tuning_options(Settings(tuning={"bogus": 1}))
    with pytest.raises(UsageError, match="n_steps"):
        tuning_options(Settings(tuning={"n_steps": 0}))


def test_output_folder_in_the_way_fails_before_the_bus(tmp_path):
    """--out naming a file: exit 11 at once, before any drive is looked for."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _invoke(["--interface", "socketcan", "--channel", "nosuchcan7", "--motor-inertia", "1e-3",
                 "--out", str(blocker / "sub")])
    assert "cannot use the output folder" in one_line_error(r, 11, alone=True)


def test_apply_with_other_design_limits(tmp_path):
    """The gains were designed for the result's torque limit and step (eq. 13), Ts for its filters."""
    import json

    from test_outputs import (
        make_result,  # tests/ is on sys.path (rootdir conftest-less layout)
    )

    (tmp_path / "result.json").write_text(json.dumps(make_result(with_biquads=False)))
    r = _invoke(["apply", str(tmp_path), "--torque-limit", "5"])
    assert "designed for" in _refused(r)
    r = _invoke(["apply", str(tmp_path), "--sample-time", "0.002"])
    assert "differs from the result's" in _refused(r)
