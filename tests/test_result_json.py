"""result.json both ways: the typed Result reads files written by earlier versions (schema 1),
writes them back unchanged, keeps keys it does not know, and refuses what is not a result.

tests/data holds two result.json files written by `commission --yes` of earlier commits, before
the sections were typed: 40d7141 (elastic plant; no model.kind, no request) and 5a1b372 (rigid,
with the step request and the inertia fields).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from commissioning.errors import UsageError
from commissioning.method import Result
from commissioning.method.excitation import LevelPlan
from commissioning.method.margins import Margins
from commissioning.method.model import RationalFit
from commissioning.method.resonance import Biquad
from commissioning.method.response import StepPrediction
from commissioning.verification import Verification

DATA = Path(__file__).with_name("data")
OLD_FILES = ["result-40d7141-elastic.json", "result-5a1b372-rigid.json"]


def _old(name: str) -> dict:
    return json.loads((DATA / name).read_text())


@pytest.mark.parametrize("name", OLD_FILES)
def test_old_files_read_typed_and_write_back_unchanged(name):
    d = _old(name)
    r = Result.from_json((DATA / name).read_text())
    back = r.to_dict()
    # every key, nothing added, nothing lost; ``options`` gains the constants added since, at
    # their defaults
    assert {k: v for k, v in back.items() if k != "options"} == {k: v for k, v in d.items() if k != "options"}
    assert back["options"].items() >= d["options"].items()
    assert Result.from_dict(json.loads(r.to_json())).to_dict() == back
    # the sections are their types, with the file's figures
    assert r.model.k == d["model"]["k"] and r.model.tp == d["model"]["tp"]
    assert r.pi.kp == d["pi"]["kp"] == r.kp and r.pi.ti == d["pi"]["ti"]
    assert r.friction.kf == d["friction"]["kf"] and r.noise.velocity_rms_rad_s == d["noise"]["velocity_rms_rad_s"]
    assert isinstance(r.verification, Verification) and r.verification.passed is True
    assert r.verification.measured.time_constant_s == d["verification"]["measured"]["time_constant_s"]
    assert isinstance(r.prediction, StepPrediction) and isinstance(r.prediction.time_s, np.ndarray)
    assert r.prediction.velocity_rad_s.tolist() == d["prediction"]["velocity_rad_s"]
    assert isinstance(r.margins, Margins) and r.margins.phase_margin_deg == d["margins"]["phase_margin_deg"]
    assert all(isinstance(lv, LevelPlan) for lv in r.excitation.levels)
    assert r.excitation.levels[0].t_tot == d["excitation"]["levels"][0]["t_tot"]
    assert all(isinstance(b, Biquad) for b in r.biquads)
    assert r.drive.identity == d["drive"]["identity"] and r.drive.node_id == 1
    assert r.limits.torque_nm == d["limits"]["torque_nm"] and r.options.n_grid == d["options"]["n_grid"]
    assert np.allclose(r.frf.hv, np.array(d["frf"]["hv_re"]) + 1j * np.array(d["frf"]["hv_im"]))


def test_the_older_file_lacks_what_came_later():
    r = Result.from_dict(_old("result-40d7141-elastic.json"))
    assert r.model.kind is None and r.model.jtot_kg_m2 is None and r.request is None
    assert "kind" not in r.to_dict()["model"] and "request" not in r.to_dict()
    fit = r.model.rational_fit  # the elastic plant's two-mass fit, typed
    assert isinstance(fit, RationalFit) and len(fit.modes) == len(r.resonances) == 1
    assert r.resonances[0].omega_pole == fit.modes[0].omega_pole
    assert r.filters.mode == "default" and r.filters.tried


def test_the_newer_file_has_the_step_request():
    d = _old("result-5a1b372-rigid.json")
    r = Result.from_dict(d)
    assert r.model.kind == d["model"]["kind"] and r.request.step_rad_s == d["request"]["step_rad_s"]


def test_keys_this_version_does_not_know_are_kept():
    d = _old("result-5a1b372-rigid.json")
    d["model"]["stiffness_nm_rad"] = 12.5  # a section key a newer writer added
    d["friction"]["viscous"] = {"bm": 0.03}
    d["axes"] = [{"node_id": 2}]  # a newer top-level section
    r = Result.from_dict(d)
    assert r.model["stiffness_nm_rad"] == 12.5 and r.model.get("stiffness_nm_rad") == 12.5
    assert r.model["k"] == r.model.k and r.extra["axes"] == [{"node_id": 2}]
    back = r.to_dict()
    assert back["model"] == d["model"] and back["friction"] == d["friction"] and back["axes"] == d["axes"]


@pytest.mark.parametrize("edit,fragment", [
    (lambda d: d.update(schema=2), "unsupported schema 2"),
    (lambda d: d.pop("pi"), "missing key 'pi'"),
    (lambda d: d.update(model=3), "model must be an object"),  # result_check's validator
    (lambda d: d["limits"].update(torque_nm=-1.0), "limits.torque_nm"),
    (lambda d: d["prediction"].pop("time_s"), "does not have the layout of schema 1"),
    (lambda d: d["excitation"]["levels"][0].pop("alpha"), "does not have the layout of schema 1"),
])
def test_what_is_not_a_result_is_refused_in_one_line(edit, fragment):
    d = _old("result-5a1b372-rigid.json")
    edit(d)
    with pytest.raises(UsageError, match=fragment) as info:
        Result.from_dict(d, "run1/result.json")
    assert "\n" not in str(info.value) and str(info.value).startswith("run1/result.json")
    with pytest.raises(UsageError, match="not JSON"):
        Result.from_json("{")
