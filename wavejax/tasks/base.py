"""What every task shares: state, the 500 Hz tick with the controller fused in, reset and the 20 Hz step.

A task module (lift, door, wipe) supplies a :class:`TaskSpec` of pure hooks: how to sample an episode,
how an episode changes the model, what it observes and when it succeeds. :func:`build` turns a spec and an
architecture into a :class:`Task` of jittable functions written for one environment; batch with ``vmap``.

A tick follows MuJoCo's ``mj_step1`` / control / ``mj_step2`` split: the controller reads the kinematics of
the position and velocity stages and writes the torques for the actuation, constraint solve and Euler update,
so a tick is one forward pass and the controller is never a tick stale. It is written once over the backend
that supplies those stages (``wavejax.physics``, MJX or mujoco C: docs/design.md#one-simulation-core-two-backends).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from wavejax import architectures, controllers, robot as robot_lib, spatial
from wavejax.controllers import ControllerState, Gains
from wavejax.physics import mjx as mjx_physics, mujoco_c

TICKS = 25                 # physics ticks per policy step (500 Hz / 20 Hz)
POLICY_DT = TICKS * controllers.DT
GRIPPER_RATE = 0.2         # change of the normalised finger state per policy step (robosuite)
#: matmul precision of the physics and the controller (the policy keeps the default): under a GPU's TF32 default,
#: MJX's contact forces end Wipe episodes that mujoco C finishes (docs/performance.md#backend-agreement)
PRECISION = "highest"


class TaskParams(NamedTuple):
    """Everything numeric a rollout depends on, as arrays: vmap over any leaf without recompiling."""

    gains: Gains
    ranges: Any            # the task's randomisation ranges (a NamedTuple of arrays)


class TaskState(NamedTuple):
    data: Any              # the backend's data: an mjx.Data, or mujoco C's physics.mujoco_c.CData
    ctrl: ControllerState
    episode: Any           # the task's sampled episode constants (a NamedTuple of arrays)
    task: Any              # the task's own state, updated every tick (e.g. Wipe's wiped blobs); () if none
    command: jax.Array     # (6,) the 20 Hz command now in force; an interpolation starts from it
    gripper: jax.Array     # () normalised finger state in [-1, 1]; +1 is closed
    obs: dict
    reward: jax.Array      # ()
    success: jax.Array     # () bool
    done: jax.Array        # () bool
    nan: jax.Array         # () bool: the physics produced a non-finite state; the episode ended there
    t: jax.Array           # () int32 policy steps taken


def full_precision(fn: Callable) -> Callable:
    """``fn`` traced with matmuls at :data:`PRECISION`."""
    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision(PRECISION):
            return fn(*args, **kwargs)
    return wrapped


def no_task_state(m: mjx.Model, d: mjx.Data, episode) -> tuple:
    """``init_task`` of a task without state of its own."""
    del m, d, episode
    return ()


def keep_task_state(m: mjx.Model, d: mjx.Data, episode, task):
    """``update_task`` of a task without state of its own."""
    del m, d, episode
    return task


class TaskSpec(NamedTuple):
    """The hooks a task module provides; ids are captured in the closures.

    A task with state beyond the physics (Wipe's wiped mask) supplies ``init_task`` and ``update_task``, which
    runs after every 500 Hz tick on that tick's data (positions and contacts of its start, constraint forces of
    its solve), so nothing inside a policy step is missed; ``observe`` and ``evaluate`` see it at the step's end.
    """

    name: str
    horizon: int                                  # policy steps per episode
    has_gripper: bool
    default_ranges: Callable[[], Any]
    sample_episode: Callable[[Any, jax.Array], Any]          # (ranges, key) -> episode
    episode_model: Callable[[mjx.Model, Any], mjx.Model]     # (m, episode) -> m for this episode
    initial_qpos: Callable[[jax.Array, Any, jax.Array], jax.Array]  # (qpos0, episode, q_arm) -> qpos
    observe: Callable[[mjx.Model, mjx.Data, Any, Any], dict]    # (m, d, episode, task) -> task observation
    evaluate: Callable[[mjx.Model, mjx.Data, Any, Any], tuple]  # (m, d, episode, task) -> (success, reward, failed)
    init_task: Callable[[mjx.Model, mjx.Data, Any], Any] = no_task_state         # (m, d, episode) -> task
    update_task: Callable[[mjx.Model, mjx.Data, Any, Any], Any] = keep_task_state  # after each tick


class Task(NamedTuple):
    """A task bound to an architecture. Functions are pure and written for one environment."""

    name: str
    arch: architectures.Architecture
    loop: str
    horizon: int
    has_gripper: bool
    mj_model: mujoco.MjModel
    model: mjx.Model
    robot: robot_lib.Robot
    backend: str           # "mjx" or "c" (wavejax.physics)
    physics: Any           # the backend bound to this scene (physics.mjx.Backend or physics.mujoco_c.Backend)
    spec: TaskSpec
    default_params: Callable[[], TaskParams]
    reset: Callable[[TaskParams, jax.Array], TaskState]
    step: Callable[[TaskParams, TaskState, jax.Array], TaskState]
    advance: Callable[..., tuple]
    finger_target: Callable[[jax.Array], jax.Array]
    obs_spec: Callable[[], dict]   # () -> {key: jax.ShapeDtypeStruct} of one environment's observation


def hold_or_ramp(interpolate, latency=0):
    """Command source for a policy: hold the new command, or ramp to it from the previous one.

    Args:
      interpolate: hold (False) or ramp (True); a Python bool, or a traced () bool so a sweep can vmap it.
      latency: policy latency [control ticks], 0 <= latency < TICKS, Python or traced: for its first
        ``latency`` ticks a step keeps the previous step's last command, then holds the new one or ramps to
        it over the remaining ``TICKS - latency``.

    Returns:
      ``source(source_state, controller_state, k) -> (command, source_state)`` over
      ``source_state = (command in force, new command)``.
    """
    if isinstance(latency, (int, float)) and not 0 <= latency < TICKS:
        raise ValueError(f"latency = {latency} ticks; allowed 0 <= latency < {TICKS}")
    static = isinstance(interpolate, bool) and isinstance(latency, (int, float)) and latency == 0

    def source(ss, cs, k):
        del cs
        prev, new = ss
        if static:  # the common case, without the where's
            if interpolate:
                return prev + (new - prev) * ((k + 1.0) / TICKS), ss
            return new, ss
        lat = jnp.asarray(latency, jnp.float32)
        ramp = prev + (new - prev) * ((k - lat + 1.0) / (TICKS - lat))
        command = jnp.where(jnp.asarray(interpolate), ramp, new)
        return jnp.where(k < lat, prev, command), ss

    return source


def build(spec: TaskSpec, mj_model: mujoco.MjModel, arch: str = "WA",
          controller_config: controllers.ControllerConfig | None = None, backend: str = "mjx",
          sensored: mujoco.MjModel | None = None) -> Task:
    """Bind a task spec to an architecture and a physics backend and return its jittable functions.

    Args:
      arch: the architecture's name (``wavejax.architectures``).
      controller_config: the default gains and the (static) wave loop; the published gains and the
        closed-form loop if None.
      backend: ``"mjx"`` or ``"c"`` (``wavejax.physics``; ``tasks.make`` resolves ``"auto"``).
      sensored: for ``"c"``, the scene compiled with the hand's contact sensor
        (``robot.load_model(..., hand_wrench=True)``).
    """
    arch_ = architectures.get(arch)
    controller_config = controller_config or controllers.ControllerConfig()
    loop = controller_config.loop
    rb = robot_lib.make_robot(mj_model)
    controller = controllers.CONTROLLERS[arch_.controller]
    tau_limit = jnp.asarray(rb.tau_limit, jnp.float32)
    qpos0 = jnp.asarray(mj_model.qpos0, jnp.float32)
    if mj_model.nu != len(rb.arm_ctrl) + len(rb.finger_ctrl):
        raise ValueError(f"{spec.name}: the scene has {mj_model.nu} actuators; a task's are the arm's 7 motors and "
                         "the finger servos alone")
    ctrl0 = jnp.zeros(mj_model.nu, jnp.float32)

    def default_params() -> TaskParams:
        return TaskParams(gains=controller_config.gains(), ranges=spec.default_ranges())

    def finger_target(gripper):
        """The finger servos' target [m] for a normalised finger state (+1 closed, -1 open)."""
        return robot_lib.FINGER_OPEN * 0.5 * (1.0 - gripper)

    def move_gripper(gripper, gripper_cmd):
        """The finger state after one policy step of ``gripper_cmd`` (its sign: close, hold or open)."""
        if not spec.has_gripper:
            return gripper
        return jnp.clip(gripper + GRIPPER_RATE * jnp.sign(gripper_cmd), -1.0, 1.0)

    def controls(tau, gripper):
        """The actuator controls (nu,): the arm's torques, then the finger servos' target."""
        ctrl = ctrl0.at[rb.arm_ctrl].set(tau)
        if spec.has_gripper:
            ctrl = ctrl.at[rb.finger_ctrl].set(finger_target(gripper))
        return ctrl

    def observe(m_ep, d, episode, task, ctrl_mean):
        """The observation of one environment: the robot's, then the task's (``spec.observe``); ``ctrl_mean``
        holds the step's tick-mean ``u``, ``v`` and ``xd_r``; ``"force"`` is the hand's ``robot.contact_wrench``."""
        obs = {
            "ee_pos": d.site_xpos[rb.tcp_site],
            "ee_quat": spatial.mat_to_quat(d.site_xmat[rb.tcp_site].reshape(3, 3)),
            "prev_u": ctrl_mean["u"],
            "prev_v": ctrl_mean["v"],
            "prev_xd_r": ctrl_mean["xd_r"],
            "force": robot_lib.contact_wrench(m_ep, rb, d),
        }
        if spec.has_gripper:
            obs["gripper_qpos"] = d.qpos[rb.finger_qpos]
        obs.update(spec.observe(m_ep, d, episode, task))
        return obs

    def probe(m_ep, d, episode):
        """Everything one policy step reads of the data (mujoco C's backend finds its fields by tracing it)."""
        robot_lib.kinematics(m_ep, rb, d, jnp.zeros((len(rb.arm_dof),) * 2, jnp.float32))
        state = spec.update_task(m_ep, d, episode, spec.init_task(m_ep, d, episode))
        zero = jnp.zeros(6, jnp.float32)
        observe(m_ep, d, episode, state, {"u": zero, "v": zero, "xd_r": zero})
        spec.evaluate(m_ep, d, episode, state)
        return ()

    if backend == "mjx":
        phys = mjx_physics.make(mj_model)
    elif backend == "c":
        if sensored is None:
            raise ValueError("backend = 'c' needs the scene compiled with the hand's contact sensor (sensored)")
        episode_example = jax.eval_shape(spec.sample_episode, spec.default_ranges(), jax.random.key(0))
        phys = mujoco_c.make(mj_model, sensored, rb, probe, spec.episode_model, episode_example)
    else:
        raise ValueError(f"backend = {backend!r} is unknown; allowed: ['mjx', 'c']")
    m = phys.model

    @full_precision
    def reset(params: TaskParams, key: jax.Array, sim=0) -> TaskState:
        """A new episode from ``key``; ``sim`` is the id of the simulation that holds it (mujoco C's backend:
        unique within a batch; ``rollout`` numbers them)."""
        k_ep, k_q = jax.random.split(key)
        episode = spec.sample_episode(params.ranges, k_ep)
        m_ep = spec.episode_model(m, episode)
        q_arm = jnp.asarray(robot_lib.Q_INIT, jnp.float32) + params.ranges.joint_noise * jax.random.normal(k_q, (7,))
        qpos = spec.initial_qpos(qpos0, episode, q_arm)
        gripper = jnp.float32(-1.0)
        ctrl = ctrl0
        if spec.has_gripper:
            qpos = qpos.at[rb.finger_qpos].set(finger_target(gripper))
            ctrl = ctrl.at[rb.finger_ctrl].set(finger_target(gripper))
        d = phys.start(m_ep, qpos, ctrl, sim)
        cs = controllers.init_state(robot_lib.kinematics(m_ep, rb, d, phys.arm_mass(m_ep, rb, d)))
        task = spec.init_task(m_ep, d, episode)
        zero = jnp.zeros(6, jnp.float32)
        obs = observe(m_ep, d, episode, task, {"u": zero, "v": zero, "xd_r": zero})
        success, reward, _ = spec.evaluate(m_ep, d, episode, task)
        return TaskState(data=d, ctrl=cs, episode=episode, task=task, command=zero, gripper=gripper, obs=obs,
                         reward=reward, success=success, done=jnp.bool_(False), nan=jnp.bool_(False),
                         t=jnp.int32(0))

    @full_precision
    def advance(params: TaskParams, state: TaskState, gripper_cmd, source, source_state):
        """One policy step of 25 ticks, commands drawn per tick from ``source``.

        ``source(source_state, controller_state, k) -> (command (6,), source_state)`` is called at tick
        ``k`` with the controller state before that tick (so a teleoperation master sees the last reflected
        wave). A finished episode (``state.done``) comes back unchanged (mujoco C does not step it).
        Returns (new task state, final source state, per-tick records (25, ...)).
        """
        m_ep = spec.episode_model(m, state.episode)
        gripper = move_gripper(state.gripper, gripper_cmd)
        active = ~state.done

        def tick(carry, k):
            d, cs, ss, task = carry
            command, ss = source(ss, cs, k)
            d = phys.sense(m_ep, d)
            with jax.named_scope("controller"):
                kin = robot_lib.kinematics(m_ep, rb, d, phys.arm_mass(m_ep, rb, d))
                tau, cs = controller(params.gains, cs, command, kin, tau_limit=tau_limit, loop=loop)
            d = phys.advance(m_ep, d, controls(tau, gripper), active)
            with jax.named_scope("task_update"):
                task = spec.update_task(m_ep, d, state.episode, task)
            return (d, cs, ss, task), {"command": command, "u": cs.u, "v": cs.v, "xd_r": cs.xd_r, "xd_e": kin.twist}

        (d, cs, source_state, task), ticks = jax.lax.scan(
            tick, (state.data, state.ctrl, source_state, state.task), jnp.arange(TICKS, dtype=jnp.float32))
        d = phys.settle(m_ep, d)  # observe the pose after the last update
        finite = phys.finite(d)
        mean = {k: jnp.mean(ticks[k], axis=0) for k in ("u", "v", "xd_r")}
        obs = observe(m_ep, d, state.episode, task, mean)
        success, reward, failed = spec.evaluate(m_ep, d, state.episode, task)
        success = success & finite
        t = state.t + 1
        new = TaskState(data=d, ctrl=cs, episode=state.episode, task=task, command=ticks["command"][-1],
                        gripper=gripper, obs=obs, reward=jnp.where(finite, reward, 0.0), success=success,
                        done=success | failed | ~finite | (t >= spec.horizon), nan=~finite, t=t)
        new = jax.tree.map(lambda old, nw: jnp.where(state.done, old, nw), state, new)
        return new, source_state, ticks

    def step(params: TaskParams, state: TaskState, action: jax.Array) -> TaskState:
        """Apply a 20 Hz action (7,): the 6-D command of the architecture, then the gripper command (which a
        task without a gripper ignores, but which must be there: one action layout for every task)."""
        action = jnp.asarray(action, jnp.float32)
        if action.shape != (7,):
            raise ValueError(f"{spec.name} step: action.shape = {action.shape}; must be (7,), the 6-D command "
                             "then the gripper command (vmap the step for a batch)")
        source = hold_or_ramp(arch_.interpolate)
        new, _, _ = advance(params, state, action[6], source, (state.command, action[:6]))
        return new

    @functools.cache
    def obs_spec() -> dict:
        """The observation of one environment, as shape structs (traced once, nothing run)."""
        return jax.eval_shape(reset, default_params(), jax.random.key(0)).obs

    return Task(name=spec.name, arch=arch_, loop=loop, horizon=spec.horizon, has_gripper=spec.has_gripper,
                mj_model=mj_model, model=m, robot=rb, backend=backend, physics=phys, spec=spec,
                default_params=default_params, reset=reset, step=step, advance=advance,
                finger_target=finger_target, obs_spec=obs_spec)
