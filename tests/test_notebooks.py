"""The notebooks run top to bottom (tiny, via WAVEJAX_NOTEBOOK_SMALL=1), so a broken one fails the build, and
they hold what notebooks/build.py writes. In one process the runs start in the background when collection
finishes, and these tests wait for them; under xdist each test runs its notebook (conftest.py). They check
what the notebooks printed and wrote."""

import importlib.util
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]


def _stdout(nb) -> str:
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs
                   if o.get("name") == "stdout")


def _images(nb) -> int:
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.outputs)


def test_the_committed_notebooks_carry_the_outputs_of_a_run():
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and all(c.get("execution_count") for c in code), path.name
        assert sum(len(c.outputs) for c in code) >= len(code) // 2, path.name


def test_notebooks_are_what_build_py_writes():
    spec = importlib.util.spec_from_file_location("notebook_build", ROOT / "notebooks" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    assert sorted(build.NOTEBOOKS) == sorted(p.name for p in (ROOT / "notebooks").glob("*.ipynb"))
    for name, cells in build.NOTEBOOKS.items():
        built = [(c.cell_type, c.source) for c in build.notebook(cells).cells]
        on_disk = [(c.cell_type, c.source) for c in nbformat.read(ROOT / "notebooks" / name, as_version=4).cells]
        assert built == on_disk, f"notebooks/{name} differs from notebooks/build.py: run python notebooks/build.py"


@pytest.mark.notebook("wave_variables.ipynb")
def test_wave_variables_notebook(notebook):
    nb, _, _ = notebook
    out = _stdout(nb)
    assert "d =    1 b: echo v_r(0) +0.0000" in out  # the matched port echoes nothing
    assert "(>= 0: passive)" in out


@pytest.mark.notebook("quickstart.ipynb")
def test_quickstart_notebook(notebook, record_property):
    nb, out_dir, seconds = notebook
    record_property("notebook_seconds", round(seconds, 1))
    out = _stdout(nb)
    # The task is shown (a rendered frame, or a drawing where there is no OpenGL, saying so)...
    assert "rendered a 480x360 frame offscreen" in out or "offscreen rendering is unavailable here" in out
    # ...demonstrations are collected, trained on (two checkpoints) and swept over b.
    assert "kept 4 of" in out and "rollout success by epoch: {1: " in out
    assert all((out_dir / "wa" / f"epoch_{e:05d}.ckpt").is_file() for e in (1, 2))
    assert "8 rollouts: compile" in out and (out_dir / "sweep.png").is_file()
    assert _images(nb) >= 4  # the frame (or drawing), the demo traces, the loss curve, the sweep
    print(f"quickstart notebook: {seconds:.0f} s in its kernel")
