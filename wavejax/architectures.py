"""Control architectures (docs/spec.md §3): the one place that maps a name to how an action reaches the robot.

An architecture fixes three things:

* ``controller``: which tick function of :mod:`wavejax.controllers` turns the 6-D command into torques;
* ``interpolate``: whether the 20 Hz command is held over the 25 ticks of a policy step, or ramped
  linearly from the previous command to the new one;
* ``label``: which recorded channel a policy of this architecture learns to predict (the wave ``u`` that
  reached the robot, or the reference twist ``xd_r`` that it executed).

Besides the paper's four there is ``WA_FORCE``, the force-input controller of eq. (8) with a held wave.
"""

from __future__ import annotations

from typing import NamedTuple


class Architecture(NamedTuple):
    name: str
    controller: str
    interpolate: bool
    label: str                 # "u" or "xd_r"
    action_obs: tuple          # observation keys that carry the previous action (and reaction)


ARCHITECTURES: dict[str, Architecture] = {
    a.name: a
    for a in (
        Architecture("MA", "motion_impedance", True, "xd_r", ("prev_xd_r",)),
        Architecture("WA", "wave_impedance", False, "u", ("prev_u", "prev_v")),
        Architecture("WA_OSC", "wave_osc", False, "u", ("prev_u", "prev_v")),
        Architecture("WA_INT", "wave_impedance", True, "u", ("prev_u", "prev_v")),
        Architecture("WA_FORCE", "force_input", False, "u", ("prev_u", "prev_v")),
    )
}


#: controllers a teleoperation slave can run: the wave ones (MA's motion controller takes no wave).
WAVE_CONTROLLERS = ("wave_impedance", "wave_osc", "force_input")


def demo_controller(name: str) -> str | None:
    """The slave controller demonstrations for ``name`` must be collected with; None if any will do.

    A wave label only means what it meant during teleoperation under the same controller (docs/spec.md §3).
    MA learns the reference motion the slave executed, which its motion controller reproduces (replayed
    open loop, it succeeds), so MA trains on any wave controller's demonstrations.
    """
    a = get(name)
    return None if a.controller not in WAVE_CONTROLLERS else a.controller


def teleop_arch(name: str) -> str:
    """The architecture whose slave a dataset for ``name`` is teleoperated through: ``name`` itself for a
    wave architecture with its own controller (WA_OSC, WA_FORCE), else WA (the impedance slave, whose
    demonstrations serve MA, WA and WA_INT)."""
    need = demo_controller(name)
    return "WA" if need in (None, "wave_impedance") else name


def same_training(a: str, b: str) -> bool:
    """Whether policies of ``a`` and ``b`` learn the same thing: the same demonstrations (slave controller),
    the same previous-action observation and the same label, so that only how the output is executed
    differs (WA and WA_INT: held or ramped waves). Training one serves both."""
    x, y = get(a), get(b)
    return (x.label, x.action_obs, teleop_arch(a)) == (y.label, y.action_obs, teleop_arch(b))


def get(name: str) -> Architecture:
    """Look an architecture up by name, with an error that lists the allowed ones."""
    try:
        return ARCHITECTURES[name]
    except KeyError:
        raise ValueError(f"architecture = {name!r} is unknown; allowed: {sorted(ARCHITECTURES)}") from None
