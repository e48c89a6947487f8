"""END-TO-END with vendor object dictionaries: `commission --eds FILE --profile ...` against the
simulated drive presenting that EDS/DCF (tests/data/eds, see SOURCE.md) on the paper's elastic
plant behind per-mille torque (10 mNm steps at 10 Nm rated), rpm velocity and 2^16 increments
per revolution.

The reference is the same run through the simulator's own profile (uNm, urad/s, 10 urad): the
method must find the same axis through the coarse units (Kf within max(2 %, one torque count),
k within 1 %, tp within 2 %, dip and peak within 2 %), and the tool must refuse the values of
these files that are no limit (exit 2, one line naming the object and its value).
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from commissioning.cli import main
from tests.support.cli import one_line_error

EDS_DIR = Path(__file__).parent / "data" / "eds"
ELMO = EDS_DIR / "Elmo_Gold.dcf"
EPOS4 = EDS_DIR / "maxon_EPOS4_0110h_6551h.eds"
ZEROERR = EDS_DIR / "ZeroErr_eDriver_V1.5.eds"
LIMITS = ["--torque-limit", "10", "--speed-limit", "300", "--position-limit", "500"]
TORQUE_COUNT_NM = 0.01  # one per mille of the simulator's default 10 Nm rated torque


def _commission(out: Path, *args) -> tuple:
    channel = f"vendor-{uuid.uuid4().hex[:8]}"
    r = CliRunner().invoke(main, ["run", "--simulate", "--plant", "elastic", "--channel", channel,
                                  "--dry-run", "--out", str(out), *map(str, args)])
    result = json.loads((out / "result.json").read_text()) if (out / "result.json").exists() else None
    return r, result


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    r, result = _commission(tmp_path_factory.mktemp("ref") / "out", *LIMITS)
    assert r.exit_code == 0, r.output
    assert result["drive"]["profile"] == "sim"
    return result


def _assert_same_axis(result: dict, ref: dict) -> None:
    kf, kf_ref = result["friction"]["kf"], ref["friction"]["kf"]
    assert abs(kf - kf_ref) <= max(0.02 * kf_ref, TORQUE_COUNT_NM), (kf, kf_ref)
    assert result["model"]["k"] == pytest.approx(ref["model"]["k"], rel=0.01)
    assert result["model"]["tp"] == pytest.approx(ref["model"]["tp"], rel=0.02)
    dip, ref_dip = result["resonances"][0], ref["resonances"][0]
    assert dip["omega_a"] == pytest.approx(ref_dip["omega_a"], rel=0.02)
    assert dip["omega_r"] == pytest.approx(ref_dip["omega_r"], rel=0.02)


@pytest.mark.parametrize("eds,profile,extra", [
    (ELMO, "cia402", []),  # Elmo Gold DCF, standard objects only
    # ZeroErr eDriver (eRob joints): no 0x608F, 0x6072, 0x60A9; 0x6076 and 0x6080 without a value
    (ZEROERR, "cia402", ["--increments-per-rev", 65536]),
    # Maxon EPOS4 with standard objects only: no 0x1006 (the profile's fixed 1 ms), no 0x608F
    (EPOS4, "cia402", ["--increments-per-rev", 65536, "--rated-torque", 10]),
    pytest.param(EPOS4, "epos4", ["--increments-per-rev", 65536, "--rated-torque", 10],  # no 0x608F, 0x6076 = 0
                 marks=pytest.mark.slow),
])
def test_a_vendor_dictionary_through_coarse_units_finds_the_same_axis(tmp_path, reference, eds, profile, extra):
    out = tmp_path / "out"
    r, result = _commission(out, "--eds", eds, "--profile", profile, *LIMITS, *extra,
                            "--log-file", tmp_path / "bus.log")
    assert r.exit_code == 0, r.output
    assert result["drive"]["profile"] == profile
    res = result["drive"]["resolutions"]
    assert res["torque_nm"] == pytest.approx(TORQUE_COUNT_NM)
    assert res["velocity_rad_s"] == pytest.approx(2 * 3.141592653589793 / 60)  # rpm
    assert res["position_rad"] == pytest.approx(2 * 3.141592653589793 / 2**16)
    _assert_same_axis(result, reference)
    assert (out / "process-data.dbc").is_file()
    # the friction staircase in whole torque counts, at least one a step
    from commissioning.trace_io import read_trace

    trace, _ = read_trace(out / "trace.csv")
    stairs = np.unique(np.abs(trace.arrays("friction+")["torque_nm"]))
    stairs = stairs[stairs > 0]
    assert np.allclose(stairs / TORQUE_COUNT_NM, np.round(stairs / TORQUE_COUNT_NM), atol=1e-6)
    assert stairs.size > 1 and np.diff(stairs).min() >= TORQUE_COUNT_NM * (1 - 1e-6)
    if profile == "cia402":
        assert "has no tuning objects; nothing vendor-specific is written" in r.output


@pytest.mark.parametrize("eds,args,line", [
    (ELMO, ["--speed-limit", "300", "--position-limit", "500"],
     "0x6072 = 50000 per mille (500 Nm) is no limit: give --torque-limit"),
    (ELMO, ["--torque-limit", "10", "--position-limit", "500"],
     "0x6080 = 0xFFFFFFFF (4.49768e+08 rad/s) is no limit: give --speed-limit"),
])
def test_values_that_are_no_limit_are_named_and_the_operators_asked_for(tmp_path, eds, args, line):
    r, result = _commission(tmp_path / "out", "--eds", eds, "--profile", "cia402", *args)
    assert one_line_error(r, 2) == f"commission: error: {line}"
    assert result is None  # nothing ran


def test_epos4_has_no_max_torque_and_says_so(tmp_path):
    r, _ = _commission(tmp_path / "out", "--eds", EPOS4, "--profile", "epos4", "--speed-limit", "300",
                       "--position-limit", "500", "--increments-per-rev", 65536, "--rated-torque", 10)
    assert r.exit_code == 2, r.output
    assert "commission: error: the drive has no max torque (0x6072 absent): give --torque-limit" in r.output
    assert "0x1017 = 0: the drive sends no heartbeat" in r.output  # found by SDO all the same


def test_a_drive_without_csv_is_not_written_when_nothing_could_check_it(tmp_path):
    """The EPOS4 file's 0x6502 = 0x225 (bits 0, 2, 5, 9: no cyclic synchronous velocity): the
    verification step could not run, so the tool refuses to write before the axis moves (it
    used to write, fail to enter mode 9 and write the old values back: exit 6)."""
    channel = f"vendor-{uuid.uuid4().hex[:8]}"
    r = CliRunner().invoke(main, ["run", "--simulate", "--plant", "elastic", "--channel", channel, "--yes",
                                  "--out", str(tmp_path / "out"), "--eds", str(EPOS4), "--profile", "epos4",
                                  *LIMITS, "--increments-per-rev", "65536", "--rated-torque", "10",
                                  "--torque-constant", "1"])
    assert one_line_error(r, 2) == ("commission: error: 0x6502 = 0x00000225: the drive names no cyclic synchronous "
                                    "velocity (bit 8), the mode the verification step runs in, so nothing written "
                                    "could be checked: give --dry-run (the parameters are in the outputs)")
    assert not (tmp_path / "out" / "result.json").exists()  # nothing ran
    assert "Written" not in r.output
