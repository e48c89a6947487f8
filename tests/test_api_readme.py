"""The README's virtual-bus integration test is a test: its code block, run by pytester as a
user's test file with the package's pytest plugin."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

README = Path(__file__).resolve().parent.parent / "README.md"


def readme_example() -> str:
    text = README.read_text()
    block = re.search(r"<!-- readme-api-example:start -->\n```python\n(.*?)```\n<!-- readme-api-example:end -->",
                      text, re.S)
    assert block, "README.md has no readme-api-example block"
    return block.group(1)


def test_the_readme_example_is_short():
    lines = [line for line in readme_example().splitlines() if line.strip()]
    assert len(lines) <= 15, len(lines)
    assert "commission(" in readme_example() and "result.model.k" in readme_example()


def test_the_readme_example_passes(pytester: pytest.Pytester):
    pytester.makepyfile(test_readme_example=readme_example())
    # in a process of its own, as a user's suite runs: an in-process run puts sys.modules back
    # afterwards, dropping the numpy it imported first, and this process's next numpy import
    # then fails ("cannot load module more than once per process")
    pytester.runpytest_subprocess("-p", "sim.pytest_plugin", "-q").assert_outcomes(passed=1)
