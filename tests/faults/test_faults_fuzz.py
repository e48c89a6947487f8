"""Fuzzed inputs through the real CLI, a derandomized subset of ``python -m benchmarks.fuzz_inputs``.

The same hypothesis strategies as the benchmark (mutations of a real result.json and trace.csv,
config TOML, plant files, raw garbage), fewer examples, the same rule: each input gets one of
the exits its kind may give (2 refused; 3 no drive on the bus for a valid result or config; 0
or 8 for a trace the analysis reads), never exit 1 or ``internal error``.
"""

from __future__ import annotations

import pytest

from benchmarks import fuzz_inputs

EXAMPLES = {"result": 60, "config": 60, "plant": 60, "trace": 40}


@pytest.fixture
def campaign(heavy_run, tmp_path):
    with fuzz_inputs.no_drive_quickly():
        yield fuzz_inputs.Campaign(tmp_path, heavy_run, plant_runs=0)


@pytest.mark.parametrize("kind", fuzz_inputs.KINDS)
def test_fuzzed_inputs_get_a_clear_answer(campaign, kind):
    fuzz_inputs.run_kind(campaign, kind, EXAMPLES[kind], seed=None, derandomize=True)
    assert not campaign.internal[kind], campaign.internal[kind][:3]
    assert not campaign.unexpected[kind], campaign.unexpected[kind][:3]
    assert sum(campaign.exits[kind].values()) >= EXAMPLES[kind] // 2
