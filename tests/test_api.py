"""The library in a few calls (wavejax.api), as a notebook uses it: a committed checkpoint evaluated,
its phases reported and its result written; the configs a training call builds; bad arguments refused
before any work."""

import json
import math
import time
from pathlib import Path

import pytest

from wavejax import api, tasks

FIXTURE = Path(__file__).parent / "fixtures" / "schema2.ckpt"


def test_evaluating_a_checkpoint_reports_its_phases_and_writes_its_result(tmp_path):
    """An evaluation says when it has compiled, then how far its policy steps have got, as it runs; the
    result carries the compile time apart from the run's, names the checkpoint and physics, and is what
    the JSON file holds."""
    events = []
    out = tmp_path / "results" / "eval.json"
    result = api.evaluate_checkpoint(FIXTURE, seeds=1, envs=2, backend="c", json=out,
                                     progress=lambda *e: events.append(e))
    assert events[0][0] == "compiled" and events[0][1] > 0
    steps = [e[1] for e in events[1:]]   # each device's chunk reports its own steps, interleaved
    assert all(e[0] == "step" for e in events[1:]) and min(steps) == 1 and max(steps) == result["mean_steps"]
    assert result["compile_seconds"] > 0 and result["rollouts"] == 2 and result["backend"] == "c"
    assert result["checkpoint"] == str(FIXTURE) and result["physics"] == ""
    written = json.loads(out.read_text())
    assert math.isnan(written.pop("sd")) and math.isnan(result["sd"])  # one seed: no spread over seeds
    assert written == {k: v for k, v in result.items() if k != "sd"}


def test_train_configs_take_the_size_preset_policy_fields_and_train_fields_by_name(tmp_path):
    tcfg, pcfg = api.train_configs("lift", tmp_path / "ds", tmp_path / "run", arch="MA",
                                   policy={"embed": 32, "heads": 2}, physics={"iterations": 4}, epochs=3,
                                   lr_max=1e-3)
    assert (tcfg.task, tcfg.arch, tcfg.out, tcfg.data.dataset) == ("lift", "MA", str(tmp_path / "run"),
                                                                  str(tmp_path / "ds"))
    assert (tcfg.schedule.epochs, tcfg.schedule.lr_max, tcfg.evaluation.physics) == (3, 1e-3, "iterations=4")
    assert (pcfg.layers, pcfg.hidden, pcfg.context) == tuple(tasks.CPU_SIZE[k] for k in ("layers", "hidden", "context"))
    assert (pcfg.embed, pcfg.heads) == (32, 2)
    with pytest.raises(ValueError, match=r"size = 'huge' is unknown; allowed: \['cpu', 'paper'\]"):
        api.train_configs("lift", tmp_path / "ds", tmp_path / "run", size="huge")


def test_bad_arguments_are_refused_by_name_before_any_work(synthetic, tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (lambda: api.collect_demos("pour", 4, tmp_path / "ds"), "task = 'pour'"),
        (lambda: api.collect_demos("lift", 0, tmp_path / "ds"), "demos = 0; must be >= 1"),
        (lambda: api.collect_demos("lift", 4, synthetic), "holds a dataset already; pass force=True"),
        (lambda: api.collect_demos("lift", 4, a_file), f"out = '{a_file}' is a file; give a folder"),
        (lambda: api.train_policy("lift", synthetic, a_file), f"out = '{a_file}' is a file"),
        (lambda: api.evaluate_checkpoint(FIXTURE, json=tmp_path), f"json = '{tmp_path}' is a folder"),
    ]
    before = sorted(p.name for p in tmp_path.iterdir())
    for call, message in cases:
        t0 = time.perf_counter()
        with pytest.raises(ValueError, match=message):
            call()
        assert time.perf_counter() - t0 < 5.0, message   # refused before any compiling
    assert sorted(p.name for p in tmp_path.iterdir()) == before
