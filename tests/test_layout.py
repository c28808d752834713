"""The suite's layout over xdist workers (tests/conftest.py) names what exists: a renamed module or notebook
would otherwise leave its group split or last without a word, and only the suite's time would show it."""

import conftest
from conftest import ROOT


def test_xdist_groups_name_test_modules_and_notebooks():
    for module in conftest.XDIST_GROUPS:
        assert (ROOT / "tests" / f"{module}.py").is_file(), module
    notebooks = {conftest.notebook_group(p.name) for p in (ROOT / "notebooks").glob("*.ipynb")}
    modules = {p.stem for p in (ROOT / "tests").glob("test_*.py")}
    for group in conftest.XDIST_FIRST:
        assert group in notebooks or group in conftest.XDIST_GROUPS.values() or group in modules, group
