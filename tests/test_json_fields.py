"""result.json's lists of sections are read item by item (json_fields.Fields.items): an item of
the wrong type is refused in one line naming its dotted path, as a missing or mistyped field is."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from commissioning.errors import UsageError
from commissioning.result_check import check_result

RESULT = Path(__file__).parent / "data" / "result-5a1b372-rigid.json"
FIT = {"k": 1.0, "tp": 1.0, "tp_pole": 1.0, "te": 0.0}


@pytest.mark.parametrize("edit,message", [
    (lambda d: d["excitation"]["levels"].__setitem__(0, 1.0), "excitation.levels[0] must be an object, got 1.0"),
    (lambda d: d.update(resonances=[[]]), "resonances[0] must be an object, got []"),
    (lambda d: d.update(biquads=["x"]), "biquads[0] must be an object, got 'x'"),
    (lambda d: d["model"].update(rational_fit=dict(FIT, modes=[5])),
     "model.rational_fit.modes[0] must be an object, got 5"),
    (lambda d: d.update(warnings=["ok", 3]), "warnings[1] must be a string, got 3"),
    (lambda d: d.update(warnings="ok"), "warnings must be a list, got 'ok'"),
])
def test_an_item_of_the_wrong_type_is_named_by_its_path(edit, message):
    d = json.loads(RESULT.read_text())
    check_result(json.loads(RESULT.read_text()), "run1/result.json")  # the file itself is fine
    edit(d)
    with pytest.raises(UsageError, match="^" + re.escape(f"run1/result.json: {message}") + "$"):
        check_result(d, "run1/result.json")
