"""The ``wavejax`` command: argument errors name the field, the value and what is allowed; a tiny ``wavejax
scan`` writes its table, and ``wavejax sweep`` of the members' checkpoints gives the same success."""

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from wavejax import checkpoint, cli, config, physics, scan

# The small quickstart notebook's network (conftest.py's SMALL) and the training base of test_scan.py's
# scan test (conftest.py's train_config), so the compiled programs are shared through the persistent cache.
TINY = ["--size", "cpu", "--policy", "layers=1", "--policy", "heads=2", "--policy", "embed=32",
        "--policy", "hidden=64", "--policy", "context=6", "--set", "epochs=2", "--set", "batch=32",
        "--set", "passes=1.0", "--set", "lr_max=3e-3", "--set", "lr_min=3e-4", "--set", "period_epochs=4",
        "--set", "eval_every=2", "--set", "eval_envs=0", "--no-cache"]
# The evaluation of the small quickstart's sweep: 2 policies x 2 values of b x 2 seeds x 1 environment.
EVAL = ["--axis", "gains.b=50,75", "--seeds", "2", "--envs", "1", "--chunk", "4", "--horizon", "10"]


def _scan(synthetic, out, *extra):
    return ["scan", "--task", "lift", "--arch", "WA", "--dataset", str(synthetic), "--out", str(out), *TINY,
            *extra]


ERRORS = [
    (["--hyper", "embed=32"], "--hyper embed: cannot be scanned; allowed: ['seed', 'lr_max', 'lr_min', "
                              "'weight_decay', 'dropout']"),
    (["--hyper", "lr_max=fast"], "--hyper lr_max='fast': not a valid float"),
    (["--hyper", "seed=0,1", "--hyper", "seed=2"], "repeat a field"),
    (["--hyper", "lr_min=1e-2"], "TrainConfig.schedule.lr_min = 0.01, lr_max = 0.003; need 0 < min <= max"),
    (["--lr-min-ratio", "2"], "--lr-min-ratio = 2.0; allowed (0, 1]"),
    (["--set", "epochs=many"], "--set epochs='many': not a valid int"),
    (["--set", "colour=red"], "--set colour: unknown field of TrainConfig"),
    (["--policy", "embed=31"], "embed = 31 must be a multiple of heads = 2"),
    (["--axis", "gains.q=1"], "sweep axis 'gains.q' is unknown; allowed:"),
    (["--axis", "checkpoint=0"], "--axis checkpoint: a scan's members are its checkpoint axis"),
    (["--hyper", "seed=0,1", *EVAL[:-4], "--chunk", "3"],
     "points (2 checkpoint x 2 gains.b) x seeds x envs = 4 x 2 x 1 = 8 is not a multiple of chunk = 3"),
    (["--envs", "0", "--axis", "gains.b=50"], "--axis needs rollouts: --envs >= 1"),
]


@pytest.mark.parametrize("extra,message", ERRORS, ids=[" ".join(e) for e, _ in ERRORS])
def test_scan_errors_name_the_field_value_and_what_is_allowed(synthetic, tmp_path, capsys, extra, message):
    out = tmp_path / "scan"
    assert cli.main(_scan(synthetic, out, *extra)) == 2
    err = capsys.readouterr().err
    assert err.startswith("wavejax: error: ") and message in err, err
    assert not out.exists()  # checked before anything was trained or written


def test_scan_argparse_errors_and_help(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["scan", "--seeds", "0"])
    assert e.value.code == 2 and "--seeds = 0; must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["scan", "--help"])
    assert e.value.code == 0 and "--hyper FIELD=V1,V2" in capsys.readouterr().out
    for argv, message in ((["scan", "--size", "huge"], "invalid choice: 'huge'"),
                          (["scan", "--task", "pour"], "invalid choice: 'pour'"),
                          (["evaluate", "no/such.ckpt", "--backend", "gpu"], "invalid choice: 'gpu'")):
        with pytest.raises(SystemExit) as e:  # checked before any file is read
            cli.main(argv)
        assert e.value.code == 2 and message in capsys.readouterr().err, argv


def _subparsers():
    return cli.build_parser()._subparsers._group_actions[0].choices


def test_every_verb_takes_the_backend_and_every_option_says_what_it_does_and_its_default():
    """One --backend on every verb, auto by default (mujoco C on a CPU, MJX on a GPU), and no option without
    help text; --help shows each default."""
    for name, sub in _subparsers().items():
        backend = next(a for a in sub._actions if a.dest == "backend")
        assert tuple(backend.choices) == physics.CHOICES and backend.default == "auto", name
        for action in sub._actions:
            assert action.help, (name, action.dest)
        text = sub.format_help()
        assert "(default: auto)" in text and "(default: None) (default" not in text, name
    assert physics.resolve("auto") == ("c" if jax.default_backend() == "cpu" else "mjx")


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("wavejax ")


def test_output_paths_are_checked_before_any_work(tmp_path, capsys, synthetic):
    """A bad output path is one line naming it, before anything is collected, trained or evaluated; an
    existing dataset is not overwritten without --force."""
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (["collect", "lift", "--out", str(a_file)], f"out = '{a_file}' is a file; give a folder"),
        (["collect", "lift", "--out", str(synthetic)], "holds a dataset already; pass force=True (--force)"),
        (["train", "--dataset", str(synthetic), "--out", str(a_file)], f"--out = '{a_file}' is a file"),
        (["evaluate", "x.ckpt", "--json", str(tmp_path)], f"--json = '{tmp_path}' is a folder; give a file path"),
        (["sweep", "x.ckpt", "--out", str(a_file)], f"--out = '{a_file}' is a file"),
        (["quickstart", "--out", str(a_file)], f"--out = '{a_file}' is a file"),
    ]
    before = sorted(p.name for p in tmp_path.iterdir())
    for argv, message in cases:
        t0 = time.perf_counter()
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("wavejax: error: ") and message in err and err.count("\n") == 1, err
        assert time.perf_counter() - t0 < 5.0, argv   # refused before any compiling
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_the_quickstart_reuses_only_what_matches_and_offers_fresh(tmp_path, capsys):
    out = tmp_path / "qs"
    out.mkdir()
    (out / "quickstart.json").write_text(json.dumps({"config": {**cli._quickstart_config(
        cli.build_parser().parse_args(["quickstart"])), "demos": 200}}))
    assert cli.main(["quickstart", "--out", str(out), "--demos", "20"]) == 2
    err = capsys.readouterr().err
    assert "demos: 200 there, 20 now" in err and "--fresh" in err, err


#: ``python -m wavejax`` with SIGINT handled by Python's default and not blocked, whatever the disposition and
#: mask this test's process passes on through exec (an ignored or blocked signal is inherited)
AS_A_TERMINAL_STARTS_IT = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                           "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
                           "sys.argv[0] = 'wavejax'; runpy.run_module('wavejax', run_name='__main__')")


def _signal_state(pid: int) -> str:
    """The process's signal masks and its threads' states, from /proc (for a failure's message)."""
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    threads = [(Path(t, "comm").read_text().strip(), Path(t, "stat").read_text().split(")")[1].split()[0])
               for t in sorted(Path(f"/proc/{pid}/task").iterdir())]
    return f"{[line for line in status if line.startswith('Sig')]}, threads {threads}"


def test_ctrl_c_exits_within_two_seconds_with_one_line(tmp_path):
    """Interrupted while XLA compiles (a long call into C++, during which Python runs no handler), the
    command still ends at once: one line, exit code 130, no temporary files left."""
    # the outputs go to files, not pipes: a pipe nobody reads fills and blocks the writer, which then cannot exit
    out, err_path = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with open(out, "w") as stdout, open(err_path, "w") as stderr:
        proc = subprocess.Popen([sys.executable, "-c", AS_A_TERMINAL_STARTS_IT, "collect", "lift", "--out",
                                 str(tmp_path / "ds"), "--demos", "2", "--batch", "2", "--no-cache",
                                 "--backend", "mjx"],
                                stdout=stdout, stderr=stderr, text=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while "collecting" not in out.read_text() and time.monotonic() < deadline:  # it compiles now
            assert proc.poll() is None, err_path.read_text()
            time.sleep(0.1)
        time.sleep(3.0)
        assert proc.poll() is None
        t0 = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pytest.fail(f"no exit 10 s after SIGINT; {_signal_state(proc.pid)}; stderr: {err_path.read_text()[-2000:]}")
        seconds = time.perf_counter() - t0
    finally:
        proc.kill()
    err = err_path.read_text()
    assert proc.returncode == 130 and seconds < 2.0, (proc.returncode, seconds, err)
    assert err.strip().splitlines()[-1] == "wavejax: interrupted" and "Traceback" not in err, err
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow  # a scan's training and rollouts, then a sweep: about 1.5 minutes
@pytest.mark.after_notebooks  # the quickstart's sweep program
def test_scan_writes_the_table_and_sweeping_its_members_agrees(synthetic, tmp_path, capsys):
    out = tmp_path / "scan"
    assert cli.main(_scan(synthetic, out, "--hyper", "seed=0,1", *EVAL)) == 0
    printed = capsys.readouterr().out
    assert "scanning 2 WA member(s) on lift" in printed and "epoch     2/2  loss " in printed

    report = json.loads((out / "scan.json").read_text())
    assert report["command"].startswith("wavejax scan --task lift") and report["train"]["schedule"]["epochs"] == 2
    assert report["policy"]["embed"] == 32 and report["evaluation"]["seeds"] == 2
    rows = report["members"]
    assert [r["seed"] for r in rows] == [0, 1] and len(report["history"]) == 2
    points = ["gains.b=50", "gains.b=75"]
    for r in rows:
        assert (r["lr_max"], r["lr_min"], r["weight_decay"], r["dropout"]) == (3e-3, 3e-4, 0.01, 0.1)
        assert np.isfinite(r["loss"]) and np.isfinite(r["val_loss"]) and r["rollout_nan"] == 0
        assert list(r["rollout_success_by_point"]) == points
        assert r["rollout_success"] == pytest.approx(np.mean(list(r["rollout_success_by_point"].values())))
        tc, pc, _ = config.load_policy(r["checkpoint"])  # each member's checkpoint rebuilds it alone
        assert tc.seed == r["seed"] and pc.embed == 32
    assert rows[0]["val_loss"] != rows[1]["val_loss"]

    with open(out / "scan.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == list(scan.SCAN_COLUMNS) + [f"rollout_success[{p}]" for p in points] + ["checkpoint"]
    assert [int(t["seed"]) for t in table] == [0, 1]
    assert [float(t["val_loss"]) for t in table] == [r["val_loss"] for r in rows]

    # The members' checkpoints through `wavejax sweep` (stacked, the same grid and environments): the same
    # success, point by point.
    ckpts = [r["checkpoint"] for r in rows]
    assert cli.main(["sweep", *ckpts, *EVAL, "--out", str(tmp_path / "sweep"), "--no-cache"]) == 0
    swept = json.loads((tmp_path / "sweep" / "sweep.json").read_text())["rows"]
    assert len(swept) == 4
    for s in swept:
        r = rows[ckpts.index(s["checkpoint"])]
        assert s["mean"] == r["rollout_success_by_point"][f"gains.b={s['gains.b']:g}"], s


@pytest.mark.slow  # a whole tiny quickstart, collection and evaluation in mujoco C: about 1.5 minutes
def test_the_quickstart_collects_and_evaluates_in_c_on_a_cpu(tmp_path, capsys):
    """The quickstart's ``--backend auto`` is mujoco C on a CPU for both of its physics stages: the dataset's
    manifest and the evaluation's result say so, and every episode ran to a verdict (no NaN). It trains the
    stream attention here (the quickstart notebook runs the window's): whole demonstrations, 8 a step by
    default, in a run folder of its own."""
    if jax.default_backend() != "cpu":
        pytest.skip("auto is MJX on an accelerator")
    out = tmp_path / "qs"
    assert cli.main(["quickstart", "--out", str(out), "--demos", "4", "--demos-batch", "4", "--epochs", "1",
                     "--passes", "1", "--seeds", "1", "--envs", "2", "--chunk", "2", "--backend", "auto",
                     "--attention", "stream"]) == 0
    printed = capsys.readouterr().out
    assert "physics in mujoco C" in printed and "stream attention" in printed, printed
    # one table for one architecture, the devices counted, and where everything went
    assert printed.count("success mean") == 1 and "on 2 CPU devices" in printed or jax.local_device_count() != 2
    assert f"wrote: {out / 'data'}" in printed
    manifest = json.loads((out / "data" / "manifest.json").read_text())
    assert manifest["backend"] == "c" and manifest["kept"] == 4 and manifest["nan"] == 0
    ckpt = checkpoint.load(out / "MA_stream" / "last.ckpt")
    assert ckpt["config"]["policy"]["attention"] == "stream" and ckpt["config"]["train"]["schedule"]["batch"] == 8
    result = json.loads((out / "eval_MA_stream.json").read_text())
    assert result["backend"] == "c" and result["rollouts"] == 2 and result["nan_episodes"] == 0
    assert result["successes"] + result["failures"] == 2


def test_the_evaluation_progress_says_when_it_compiled_and_how_many_rollouts_run(capsys):
    printer = cli.EvalProgress()
    printer("compiled", 3.0, 2, 250)
    printer("step", 250, 2, 2)
    assert "compiled in 3 s; running 2 rollouts" in capsys.readouterr().out
