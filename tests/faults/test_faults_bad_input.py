"""Bad input that never reaches a bus: plant files, the process data, recorded traces.

Each case must fail with the tool's own error type and one clear line naming what is wrong
(the CLI prints it as ``commission: error: ...``, exit 2). The CLI-level checks of the limits
(negative, zero, NaN, absurd, a step above the speed limit) live in tests/test_cli_usage.py.
"""

from __future__ import annotations

import pytest

from click.testing import CliRunner

from commissioning.cli import main
from commissioning.errors import UsageError
from sim.plant import PlantError, load_plant
from tests.support.cli import one_line_error

# --- plant files --------------------------------------------------------------------------
GOOD = "Jm = 2.8e-4\nJL = 0.007\nKf = 0.05\nBm = 0.032\ni = 5.0\nte = 2.5e-4\n"


@pytest.mark.parametrize("text,fragment", [
    (GOOD.replace("Jm = 2.8e-4\n", ""), "'Jm' is missing"),
    (GOOD.replace("Jm = 2.8e-4", "Jm = -2.8e-4"), "'Jm' must be positive"),
    (GOOD.replace("Jm = 2.8e-4", "Jm = 0.0"), "'Jm' must be positive"),
    (GOOD.replace("Kf = 0.05", "Kf = -0.05"), "'Kf' must not be negative"),
    (GOOD.replace("Bm = 0.032", "Bm = nan"), "'Bm' must be finite"),
    (GOOD.replace("Bm = 0.032", "Bm = inf"), "'Bm' must be finite"),
    (GOOD.replace("Bm = 0.032", 'Bm = "low"'), "'Bm' must be a number"),
    (GOOD.replace("te = 2.5e-4", "te = true"), "'te' must be a number"),
    (GOOD + "Jx = 1.0\n", "unknown plant key 'Jx'"),
    (GOOD + "K = 100.0\n", "'K' and 'C' go together"),
    (GOOD + "Ks = 0.01\n", "'Ks' (0.01) must be at least 'Kf'"),
    (GOOD + "encoder_bits = 3\n", "'encoder_bits' must be an integer in 8..32"),
    ("Jm = = 1\n", "cannot read plant file"),
    ("", "'Jm' is missing"),
])
def test_bad_plant_file(tmp_path, text, fragment):
    path = tmp_path / "plant.toml"
    path.write_text(text)
    with pytest.raises(PlantError) as info:
        load_plant(path)
    message = str(info.value)
    assert fragment in message
    assert str(path) in message and "\n" not in message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("text,fragment", [
    ("{not json", "cannot read plant file"),
    ("[1, 2, 3]", "must hold a table of keys"),
    ('{"Jm": 2.8e-4}', "'JL' is missing"),
])
def test_bad_plant_json(tmp_path, text, fragment):
    path = tmp_path / "plant.json"
    path.write_text(text)
    with pytest.raises(PlantError, match=fragment):
        load_plant(path)


def test_no_such_plant(tmp_path):
    with pytest.raises(PlantError, match="no plant preset or file named .*presets: rigid, elastic"):
        load_plant(tmp_path / "missing.toml")


def test_plant_file_that_is_a_folder(tmp_path):
    with pytest.raises(PlantError, match="no plant preset or file"):
        load_plant(tmp_path)


# --- the process data ---------------------------------------------------------------------
# The tool reads no DBC: it maps the PDOs its drive profile names and writes their DBC itself
# (tests/test_bus_pdo.py refuses the mappings it cannot carry; tests/test_profiles.py the files).


def test_a_profile_whose_pdo_names_an_object_the_drive_lacks(tmp_path):
    import canopen

    from commissioning.bus import pdo
    from commissioning.profiles import load_profile, resolve_units

    text = load_profile("sim").path.read_text().replace('"0x606C", "0x6064"', '"0x606C", "0x6063"')
    path = tmp_path / "bad.toml"
    path.write_text(text.replace('eds = "sim.eds"', f'eds = "{load_profile("sim").eds}"'))
    profile = load_profile(path)
    od = canopen.import_od(str(profile.eds), 1)
    with pytest.raises(UsageError, match="0x6063") as info:
        pdo.process_data(profile, od, resolve_units(profile, {(0x6076, 0): 10000}), 1)
    assert "\n" not in str(info.value)


# --- recorded traces given to `commission analyze` ------------------------------------------
HEADER = "time_s,torque_nm,velocity_rad_s,position_rad,phase\n"


@pytest.mark.parametrize("text,fragment", [
    ("time_s,torque_nm,velocity_rad_s,phase\n0.001,0,0,friction\n", "lacks the column position_rad"),
    ("time_s,phase\n0.001,friction\n", "lacks the columns"),
    (HEADER + "0.001,0,0,0,friction\n0.002,abc,0,0,friction\n", "line 3: torque_nm is not a number"),
    (HEADER + "0.001,0,0,0,friction\n0.002,nan,0,0,friction\n", "line 3: torque_nm is not finite"),
    (HEADER + "0.001,0,0,0,friction\n0.002,0,0\n", "line 3: 3 fields"),
    ("", "is empty"),
])
def test_analyze_a_bad_trace(tmp_path, text, fragment):
    path = tmp_path / "trace.csv"
    path.write_text(text)
    result = CliRunner().invoke(main, ["analyze", str(path), "--torque-limit", "10", "--speed-limit", "300",
                                       "--position-limit", "500", "--max-step", "200",
                                       "--motor-inertia", "2.8e-4", "--out", str(tmp_path / "out")])
    line = one_line_error(result, 2, alone=True)
    assert fragment in line and str(path) in line
    assert not (tmp_path / "out" / "result.json").exists()
