"""Control architectures (wavejax.architectures): the registry is consistent with the controllers and the
observations, and only architectures that learn the same thing are paired."""

import pytest

from wavejax import architectures, controllers
from conftest import LIFT_OBS


def test_the_registry_is_consistent_with_the_controllers_and_observations():
    """Each architecture is registered under its name, runs a registered controller, learns a recorded
    channel (a wave ``u`` exactly when its controller takes waves) and observes its own previous label;
    the paper's four and the force-input variant are there, and an unknown name lists them."""
    assert set(architectures.ARCHITECTURES) == {"MA", "WA", "WA_OSC", "WA_INT", "WA_FORCE"}
    assert set(architectures.WAVE_CONTROLLERS) < set(controllers.CONTROLLERS)
    for name, a in architectures.ARCHITECTURES.items():
        assert a.name == name and architectures.get(name) is a
        assert a.controller in controllers.CONTROLLERS, name
        assert a.label in ("u", "xd_r") and (a.label == "u") == (a.controller in architectures.WAVE_CONTROLLERS)
        assert set(a.action_obs) <= set(LIFT_OBS) and f"prev_{a.label}" in a.action_obs, name
        # the slave a dataset for it is teleoperated through runs a wave controller
        assert architectures.get(architectures.teleop_arch(name)).controller in architectures.WAVE_CONTROLLERS
    assert [n for n, a in architectures.ARCHITECTURES.items() if a.interpolate] == ["MA", "WA_INT"]
    assert architectures.demo_controller("MA") is None and architectures.demo_controller("WA_OSC") == "wave_osc"
    with pytest.raises(ValueError, match=r"architecture = 'XX' is unknown; allowed: \['MA', 'WA', 'WA_FORCE'"):
        architectures.get("XX")


def test_same_training_pairs_only_architectures_that_learn_the_same_thing():
    assert architectures.same_training("WA", "WA_INT")  # held or ramped, the same label and demos
    assert not architectures.same_training("MA", "WA")  # another label
    assert not architectures.same_training("WA", "WA_OSC")  # demos through another slave
    assert architectures.teleop_arch("MA") == "WA" and architectures.teleop_arch("WA_OSC") == "WA_OSC"
    names = sorted(architectures.ARCHITECTURES)
    pairs = {(a, b) for a in names for b in names if architectures.same_training(a, b)}
    assert pairs == {(a, a) for a in names} | {("WA", "WA_INT"), ("WA_INT", "WA")}
