"""The notebooks run top to bottom (tiny, via WAVEJAX_NOTEBOOK_SMALL=1), so a broken one fails the build."""

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]


def _execute(name, tmp_path, monkeypatch, timeout):
    monkeypatch.setenv("WAVEJAX_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("WAVEJAX_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # The kernel imports this checkout's wavejax, whatever is installed.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    return nb


def _stdout(nb) -> str:
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs
                   if o.get("name") == "stdout")


def test_wave_variables_notebook(tmp_path, monkeypatch):
    out = _stdout(_execute("wave_variables.ipynb", tmp_path, monkeypatch, timeout=300))
    assert "d =    1 b: echo v_r(0) +0.0000" in out  # the matched port echoes nothing
    assert "(>= 0: passive)" in out


@pytest.mark.slow
def test_quickstart_notebook(tmp_path, monkeypatch):
    nb = _execute("quickstart.ipynb", tmp_path, monkeypatch, timeout=1200)
    assert "rollouts: compile" in _stdout(nb)
    assert (tmp_path / "sweep.png").is_file()
