"""Shared fixtures, the notebooks' runs, and the order and grouping of tests over xdist workers. XLA's CPU
flag for MJX must be set before jax is imported (see README)."""

import os
import threading
from concurrent.futures import Future
from pathlib import Path

import wavejax  # noqa: F401  (first: it sets XLA's CPU flags, which must come before jax is imported)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402
from wavejax.policy import PolicyConfig  # noqa: E402
from wavejax.train import TrainConfig  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")
    parser.addoption("--compile-log", default=None, metavar="PREFIX",
                     help="append every trace, lowering and XLA compile of a process (each xdist worker) to "
                          "PREFIX.<worker>.jsonl, with the test that ran it; benchmarks/compile_report.py tabulates")


# --- where the suite compiles (--compile-log) ------------------------------------------------------
# A jax.monitoring listener registered here, after wavejax set XLA's flags: a plugin of its own (-p) would
# import jax before the flags are set, and MJX would then run about 10x slower on the CPU (docs/testing.md).
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration", "/jax/compilation_cache/cache_retrieval_time_sec")
_RUNNING = {"test": "(collection)"}


def pytest_configure(config):
    prefix = config.getoption("--compile-log")
    if not prefix:
        return
    import json
    import time

    logs = []  # opened at the first event: xdist's controller process runs no test and writes nothing

    def listener(event, seconds, **kwargs):
        if event in _COMPILE_EVENTS:
            if not logs:
                logs.append(open(f"{prefix}.{XDIST_WORKER or 'main'}.jsonl", "a", buffering=1))
            row = {"time": time.time(), "worker": XDIST_WORKER or "main", "test": _RUNNING["test"],
                   "event": event.rsplit("/", 1)[-1], "seconds": seconds, "fun": str(kwargs.get("fun_name", ""))}
            logs[0].write(json.dumps(row) + "\n")

    jax.monitoring.register_event_duration_secs_listener(listener)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _RUNNING["test"] = item.nodeid
    yield
    _RUNNING["test"] = "(between tests)"


#: this process's name as a pytest-xdist worker ("gw0", ...), or None when the session runs in one process
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
#: test modules that share an expensive session fixture, and so run on one xdist worker (``--dist loadgroup``),
#: which compiles it once: the vmapped MJX Lift step and reset. (The teleoperated demos, ``collected``, compile
#: mujoco C's collection, cheap enough to do on each worker that needs it: test_train, test_collect, test_data
#: and, in this group, test_architectures and test_tasks.)
XDIST_GROUPS = {"test_architectures": "lift_vstep", "test_physics": "lift_vstep", "test_tasks": "lift_vstep"}
#: the groups handed out first, longest first (the rest follow in collection order)
XDIST_FIRST = ["test_train", "lift_vstep", "notebook_quickstart", "test_collect", "test_scan"]


def notebook_group(name: str) -> str:
    """The xdist group of the test of ``notebooks/<name>``."""
    return "notebook_" + Path(name).stem


def _xdist_group(item) -> str:
    """The xdist group of a test: its notebook's, its module's shared fixture's (:data:`XDIST_GROUPS`), or
    its module's."""
    mark = item.get_closest_marker("notebook")
    if mark is not None:
        return notebook_group(mark.args[0])
    module = Path(str(item.fspath)).stem
    return XDIST_GROUPS.get(module, module)


def pytest_collection_modifyitems(config, items):
    if XDIST_WORKER:
        # Each group runs whole on one worker (pyproject's ``--dist loadgroup``), the groups handed out in
        # this order (``--no-loadscope-reorder``): the longest first, the quickstart notebook (run by its
        # test, below) and then the two merged groups, so that the tail is made of short modules.
        group = {item.nodeid: _xdist_group(item) for item in items}
        for item in items:
            item.add_marker(pytest.mark.xdist_group(group[item.nodeid]))
        rank = lambda g: XDIST_FIRST.index(g) if g in XDIST_FIRST else len(XDIST_FIRST)  # noqa: E731
        items.sort(key=lambda item: (rank(group[item.nodeid]), bool(item.get_closest_marker("after_notebooks"))))
    else:
        # The notebook tests come last, since they only wait for the notebooks started when collection
        # finished; then the tests that compile a program a notebook compiled, which by then is in the cache.
        items.sort(key=lambda item: 2 if item.get_closest_marker("after_notebooks") else
                   1 if item.get_closest_marker("notebook") else 0)
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow; run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


# --- notebooks --------------------------------------------------------------------------------------
# Each notebook runs top to bottom in a kernel of its own. In one process (-n 0) the kernels start in a
# background thread as soon as collection finishes: XLA compiles on one thread, so on a 2-core machine a
# kernel uses the core the tests leave idle. Under xdist the other worker has that core, and a notebook's
# test runs its notebook. The kernels share this session's persistent compilation cache, so a program already
# compiled by a test (or by the kernel first, for a test) is loaded instead of compiled again.

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = pytest.StashKey[dict]()


def execute_notebook(name: str, out: Path):
    """Run ``notebooks/<name>`` small (``WAVEJAX_NOTEBOOK_SMALL=1``), writing under ``out``; returns
    (executed notebook, seconds)."""
    import time

    import nbclient
    import nbformat

    out.mkdir(parents=True, exist_ok=True)
    cfg = jax.config
    env = dict(os.environ, WAVEJAX_NOTEBOOK_SMALL="1", WAVEJAX_NOTEBOOK_OUT=str(out),
               # this checkout's wavejax, whatever is installed
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               # the same cache, named by the same string: the cache key depends on it
               JAX_COMPILATION_CACHE_DIR=str(cfg.jax_compilation_cache_dir),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=str(cfg.jax_persistent_cache_min_compile_time_secs))
    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    t0 = time.perf_counter()
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(out)}}).execute(env=env)
    return nb, time.perf_counter() - t0


def pytest_collection_finish(session):
    names = list(dict.fromkeys(m.args[0] for item in session.items for m in item.iter_markers("notebook")))
    # Under xdist every worker collects every test, so a background run here would run each notebook once per
    # worker: there the notebook fixture runs its notebook when its test comes.
    if not names or session.config.option.collectonly or XDIST_WORKER:
        return
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="wavejax_notebooks_"))
    futures = {name: Future() for name in names}

    def work():
        for name, future in futures.items():
            future.set_running_or_notify_cancel()
            try:
                future.set_result(execute_notebook(name, root / Path(name).stem))
            except BaseException as e:  # handed to the test that waits for this notebook
                future.set_exception(e)

    threading.Thread(target=work, name="notebooks", daemon=True).start()
    session.config.stash[NOTEBOOKS] = {"root": root, "futures": futures}


def pytest_unconfigure(config):
    runs = config.stash.get(NOTEBOOKS, None)
    if runs is not None:
        import shutil

        shutil.rmtree(runs["root"], ignore_errors=True)


@pytest.fixture
def notebook(request, tmp_path):
    """The run of the notebook named by the test's ``notebook`` mark: (executed notebook, its output folder,
    seconds the run took). It was started in the background when collection finished or, under xdist, it
    runs now."""
    name = request.node.get_closest_marker("notebook").args[0]
    runs = request.config.stash.get(NOTEBOOKS, None)
    if runs is None:
        out = tmp_path / Path(name).stem
        nb, seconds = execute_notebook(name, out)
        return nb, out, seconds
    nb, seconds = runs["futures"][name].result(timeout=1800)
    return nb, runs["root"] / Path(name).stem, seconds


@pytest.fixture(scope="session")
def lift_wa():
    from wavejax import tasks

    return tasks.make("lift", arch="WA")


@pytest.fixture(scope="session")
def lift_c():
    """Lift WA with the physics in mujoco C."""
    from wavejax import tasks

    return tasks.make("lift", arch="WA", backend="c")


@pytest.fixture(scope="session")
def lift_step(lift_wa):
    return jax.jit(lift_wa.step)


@pytest.fixture(scope="session")
def lift_reset(lift_wa):
    return jax.jit(lift_wa.reset)


VBATCH = 8  # environments of the vmapped reset and step below


@pytest.fixture(scope="session")
def lift_vreset(lift_wa):
    """``jit(vmap(reset))`` over (params, keys): test_physics, test_tasks and test_architectures call it with
    VBATCH environments, so one program serves them all."""
    return jax.jit(jax.vmap(lift_wa.reset))


def vreset(lift_vreset, task, keys):
    """Reset ``task`` at its default params, one environment per key, through the session's ``lift_vreset``
    program (VBATCH wide, so the keys are padded and the batch cut back) where the task is Lift WA at the
    scene's own physics: a reset of another width or ``in_axes`` is another program, about 15 s of compiling
    on this CPU."""
    n = keys.shape[0]
    params = task.default_params()
    if task.name != "lift" or task.arch.name != "WA" or n > VBATCH:
        return jax.jit(jax.vmap(task.reset, in_axes=(None, 0)))(params, keys)
    keys = jnp.concatenate([keys, jax.random.split(jax.random.key(0), VBATCH - n)])
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (VBATCH,) + x.shape), params)
    return jax.tree.map(lambda x: x[:n], lift_vreset(params, keys))


@pytest.fixture(scope="session")
def lift_vstep(lift_wa):
    """``jit(vmap(step))`` over (params, states, actions), VBATCH environments (see ``lift_vreset``)."""
    return jax.jit(jax.vmap(lift_wa.step))


@pytest.fixture(scope="session")
def lift_c_vreset(lift_c):
    """``jit(vmap(reset))`` of Lift WA on mujoco C over (params, keys, sim ids), VBATCH environments."""
    return jax.jit(jax.vmap(lift_c.reset))


@pytest.fixture(scope="session")
def lift_c_vstep(lift_c):
    """``jit(vmap(step))`` of Lift WA on mujoco C over (params, states, actions), VBATCH environments."""
    return jax.jit(jax.vmap(lift_c.step))


BATCH, CHUNK = 50, 25  # teleoperated Lift, shared by the collection, Lift, label, dataset and training tests


def episode_keys(start: int, n: int):
    """Collection keys of episodes start .. start + n - 1, as ``collect.collect(..., seed=0)`` draws them."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(start, start + n))


@pytest.fixture(scope="session")
def collected(lift_c):
    """50 seeds of teleoperated Lift in mujoco C (the CPU's default backend) through one compiled function
    (two chunks of 25, one per CPU device): (the function, (keys, final states, records))."""
    from wavejax import collect, tasks

    fn = collect.collect_batch_fn(lift_c, lift_c.default_params(), tasks.operator("lift"), CHUNK)
    keys = episode_keys(0, BATCH)
    ts, recs = fn(keys, collect.live_scripts(BATCH, lift_c.horizon))
    return fn, (keys, ts, recs)


# The small quickstart notebook's network too, so the notebook, the training smoke test and the scan CLI test
# share their rollout programs.
SMALL = PolicyConfig(layers=1, heads=2, embed=32, hidden=64, context=6, dropout=0.0)


def train_config(synthetic, tmp_path, **kw):
    """A short training run's TrainConfig on the ``synthetic`` dataset into ``tmp_path / "run"``, ``kw`` by
    field name (``config.replace``): the base of the training and scan tests."""
    from wavejax import config

    return config.replace(TrainConfig(), **dict(dataset=str(synthetic), out=str(tmp_path / "run"), epochs=4, batch=32,
                                                passes=1.0, lr_max=3e-3, lr_min=3e-4, period_epochs=4, eval_every=2,
                                                eval_envs=0) | kw)


LIFT_OBS = {"ee_pos": 3, "ee_quat": 4, "gripper_qpos": 2, "cube_pos": 3, "cube_quat": 4, "cube_yaw_error": 1,
            "gripper_to_cube": 3, "prev_u": 6, "prev_v": 6, "prev_xd_r": 6, "force": 6}


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    """A dataset of 12 demos with Lift's observations whose labels are a fixed function of the current
    observation (so a policy can fit it), for fast training tests."""
    import numpy as np

    from wavejax import data

    rng = np.random.default_rng(0)
    N, T = 12, 16
    arrays = {f"obs/{k}": rng.normal(size=(N, T, d)).astype(np.float32) for k, d in LIFT_OBS.items()}
    length = rng.integers(8, T + 1, size=N).astype(np.int32)
    arrays["u"] = np.tanh(arrays["obs/ee_pos"] @ rng.normal(size=(3, 6))).astype(np.float32)
    arrays["xd_r"] = 0.1 * arrays["u"]
    arrays["gripper"] = np.sign(arrays["obs/cube_pos"][..., 0]).astype(np.float32)
    for k in ("v", "xd_e"):
        arrays[k] = np.zeros((N, T, 6), np.float32)
    arrays["u_ticks"] = np.zeros((N, T, 25, 6), np.float32)
    arrays["length"] = length
    return data.save(tmp_path_factory.mktemp("syn") / "ds", arrays, {"task": "lift"})
