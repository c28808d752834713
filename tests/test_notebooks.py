"""The notebooks run top to bottom (tiny, via WAVEJAX_NOTEBOOK_SMALL=1), so a broken one fails the build, and
they hold what notebooks/build.py writes."""

import importlib.util
import os
from pathlib import Path

import jax
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]


def _execute(name, tmp_path, monkeypatch, timeout):
    monkeypatch.setenv("WAVEJAX_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("WAVEJAX_NOTEBOOK_OUT", str(tmp_path))
    # The kernel imports this checkout's wavejax, whatever is installed.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    # ...and shares this session's persistent compilation cache (conftest.py): a program the tests compiled
    # (same task, shapes, XLA flags and devices, which the kernel inherits) is loaded instead of compiled.
    if jax.config.jax_compilation_cache_dir:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(jax.config.jax_compilation_cache_dir))
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                           str(jax.config.jax_persistent_cache_min_compile_time_secs))
    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    return nb


def _stdout(nb) -> str:
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs
                   if o.get("name") == "stdout")


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.outputs)


def test_notebooks_are_what_build_py_writes():
    spec = importlib.util.spec_from_file_location("notebook_build", ROOT / "notebooks" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    assert sorted(build.NOTEBOOKS) == sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
    for name, cells in build.NOTEBOOKS.items():
        built = [(c.cell_type, c.source) for c in build.notebook(cells).cells]
        on_disk = [(c.cell_type, c.source) for c in nbformat.read(ROOT / "notebooks" / name, as_version=4).cells]
        assert built == on_disk, f"notebooks/{name} differs from notebooks/build.py: run python notebooks/build.py"


def test_wave_variables_notebook(tmp_path, monkeypatch):
    out = _stdout(_execute("wave_variables.ipynb", tmp_path, monkeypatch, timeout=300))
    assert "d =    1 b: echo v_r(0) +0.0000" in out  # the matched port echoes nothing
    assert "(>= 0: passive)" in out


def test_quickstart_notebook(tmp_path, monkeypatch):
    nb = _execute("quickstart.ipynb", tmp_path, monkeypatch, timeout=600)
    out = _stdout(nb)
    # The task is shown (a rendered frame, or a drawing where there is no OpenGL, saying so)...
    assert "rendered a 480x360 frame offscreen" in out or "offscreen rendering is unavailable here" in out
    # ...demonstrations are collected, trained on (two checkpoints) and swept over b.
    assert "kept 4 of" in out
    assert all((tmp_path / "wa" / f"epoch_{e:05d}.ckpt").is_file() for e in (1, 2))
    assert "8 rollouts: compile" in out and (tmp_path / "sweep.png").is_file()
    assert _images(nb) >= 4  # the frame (or drawing), the demo traces, the loss curve, the sweep
