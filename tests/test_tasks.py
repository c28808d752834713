"""The task registry and Lift (Door and Wipe have files of their own): Lift in MJX holding still, free-space
motion, batching over gains, determinism, NaN handling; the physics overrides and registry errors; and Lift's
scripted operator (wavejax.tasks.operators): its approach funnel, and success on 50 teleoperated seeds in
mujoco C (100 in the slow tier)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wavejax import collect, spatial, tasks
from wavejax.tasks import lift, operators
from conftest import episode_keys


def _run(step, params, state, action, n):
    for _ in range(n):
        state = step(params, state, action)
    return state


def test_zero_wave_holds_still(lift_wa, lift_reset, lift_step):
    p = lift_wa.default_params()
    s0 = lift_reset(p, jax.random.key(0))
    s = _run(lift_step, p, s0, jnp.zeros(7), 100)  # 5 s
    assert not bool(s.nan)
    assert float(jnp.linalg.norm(s.obs["ee_pos"] - s0.obs["ee_pos"])) < 1e-3


def test_free_space_velocity_close_to_ideal(lift_wa, lift_reset, lift_step):
    # Ideal sqrt(2b) u / (2b + D) = 0.0544 m/s; joint friction costs a little (docs/spec.md §8 saw 0.051).
    p = lift_wa.default_params()
    s = _run(lift_step, p, lift_reset(p, jax.random.key(0)), jnp.array([1.0, 0, 0, 0, 0, 0, -1]), 60)
    x0 = s.obs["ee_pos"]
    s = _run(lift_step, p, s, jnp.array([1.0, 0, 0, 0, 0, 0, -1]), 20)
    vx = float(s.obs["ee_pos"][0] - x0[0]) / 1.0
    ideal = np.sqrt(150.0) / 225.0
    assert 0.85 * ideal < vx < ideal


def test_vmap_over_wave_impedance_changes_the_rollout(lift_wa, lift_reset, lift_step, lift_vreset, lift_vstep):
    p = lift_wa.default_params()
    # 8 environments: the session's vmapped reset and step, which test_architectures uses at this width too
    bs = jnp.array([50.0, 75.0, 100.0, 25.0, 125.0, 150.0, 200.0, 300.0])
    params = jax.vmap(lambda b: p._replace(gains=p.gains._replace(b=jnp.full(6, b), d=jnp.full(6, b))))(bs)
    action = jnp.array([1.0, 0, 0.5, 0, 0, 0, -1])
    s = lift_vreset(params, jax.vmap(lambda _: jax.random.key(0))(bs))
    pos = _run(lift_vstep, params, s, jnp.broadcast_to(action, (8, 7)), 20).obs["ee_pos"]
    assert pos.shape == (8, 3)
    dists = [float(jnp.linalg.norm(pos[i] - pos[j])) for i, j in ((0, 1), (1, 2), (0, 2))]
    assert min(dists) > 3e-4
    # The same steps at one value equal its batched row: vmap(step)[i] == step(i).
    p1 = jax.tree.map(lambda x: x[1], params)
    single = _run(lift_step, p1, lift_reset(p1, jax.random.key(0)), action, 20).obs["ee_pos"]
    np.testing.assert_allclose(single, pos[1], atol=1e-6)


def test_reset_randomisation_and_determinism(lift_wa, lift_reset):
    p = lift_wa.default_params()
    a, b, c = (lift_reset(p, jax.random.key(k)) for k in (1, 1, 2))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert float(jnp.abs(a.obs["cube_pos"] - c.obs["cube_pos"]).max()) > 1e-4
    keys = jax.random.split(jax.random.key(0), 64)
    eps = jax.jit(jax.vmap(lambda k: lift_wa.reset(p, k).episode))(keys)
    assert float(eps.cube_half.min()) >= 0.020 and float(eps.cube_half.max()) <= 0.022
    assert float(jnp.abs(eps.cube_pos[:, :2]).max()) <= 0.03
    np.testing.assert_allclose(eps.cube_pos[:, 2], lift.TABLE_TOP + eps.cube_half[:, 2], atol=1e-6)


def test_observation_layout_and_no_nan(lift_wa, lift_reset, lift_step):
    p = lift_wa.default_params()
    s = lift_step(p, lift_reset(p, jax.random.key(0)), jnp.zeros(7))
    shapes = {k: v.shape for k, v in s.obs.items()}
    assert shapes == {"ee_pos": (3,), "ee_quat": (4,), "prev_u": (6,), "prev_v": (6,), "prev_xd_r": (6,),
                      "force": (6,), "gripper_qpos": (2,), "cube_pos": (3,), "cube_quat": (4,),
                      "cube_yaw_error": (1,), "gripper_to_cube": (3,)}
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in s.obs.values())
    assert int(s.t) == 1 and not bool(s.done)


def test_grasp_yaw_error_is_the_turn_to_the_nearest_face():
    for yaw_e in (-0.6, 0.0, 0.4):
        ee = spatial.quat_mul(spatial.yaw_quat(jnp.float32(yaw_e)), lift.Q_DOWN)
        for rel in (-0.7, -0.2, 0.0, 0.5):  # within the cube's +-45 degrees
            for turn in (0.0, np.pi / 2, np.pi, -np.pi / 2):  # a quarter turn shows the same cube
                cube = spatial.yaw_quat(jnp.float32(yaw_e + rel + turn))
                np.testing.assert_allclose(lift.grasp_yaw_error(ee, cube), rel, atol=1e-5)
                np.testing.assert_allclose(lift.grasp_yaw_error(-ee, -cube), rel, atol=1e-5)  # either sign


def test_nan_is_flagged_and_ends_the_episode(lift_wa, lift_reset, lift_step):
    p = lift_wa.default_params()
    s = lift_reset(p, jax.random.key(0))
    s = s._replace(data=s.data.replace(qvel=s.data.qvel.at[0].set(jnp.nan)))
    s = lift_step(p, s, jnp.zeros(7))
    assert bool(s.nan) and bool(s.done) and not bool(s.success)
    # Frozen afterwards: the step count no longer moves.
    assert int(lift_step(p, s, jnp.zeros(7)).t) == int(s.t)


def test_an_action_without_the_gripper_command_is_refused(lift_wa, lift_reset, lift_step):
    """A 6-D action would read its gripper command past the end (JAX clamps the index): refused, with the
    layout named, before anything compiles."""
    p = lift_wa.default_params()
    s = lift_reset(p, jax.random.key(0))
    for bad in (jnp.zeros(6), jnp.zeros((2, 7))):
        with pytest.raises(ValueError, match=r"action.shape = .*must be \(7,\)"):
            lift_step(p, s, bad)


def test_physics_overrides_reach_the_model_and_bad_ones_name_the_field():
    m = tasks.mj_model("lift", {"iterations": 3, "ls_iterations": 4, "solver": "cg", "tolerance": 1e-6})
    assert (m.opt.iterations, m.opt.ls_iterations, m.opt.tolerance) == (3, 4, 1e-6)
    assert m.opt.solver == tasks.SOLVERS["cg"]
    assert tasks.mj_model("lift").opt.iterations == 6  # the scene file's, untouched by the override above
    assert tasks.parse_physics(["iterations=3", "solver=newton"]) == {"iterations": 3, "solver": "newton"}
    with pytest.raises(ValueError, match=r"physics\['iterations'\] = 0"):
        tasks.mj_model("lift", {"iterations": 0})
    with pytest.raises(ValueError, match=r"physics\['solvr'\] is unknown"):
        tasks.mj_model("lift", {"solvr": "cg"})
    with pytest.raises(ValueError, match="not KEY=VALUE"):
        tasks.parse_physics(["iterations"])
    # the form configs and manifests record, read back; keys in PHYSICS_OPTIONS order
    text = tasks.physics_text({"ls_iterations": 4, "iterations": 4})
    assert text == "iterations=4,ls_iterations=4"
    assert tasks.parse_physics(text) == {"iterations": 4, "ls_iterations": 4}
    assert tasks.physics_text(None) == "" and tasks.parse_physics("") == {}


def test_guard_condim_makes_only_the_guard_pairs_frictionless():
    """Lift's hand and pads against the table lose their friction rows (112 -> 76 constraint rows); the
    cube's contacts keep theirs, and a scene without guard pairs is unchanged."""
    import mujoco
    from mujoco import mjx

    m = tasks.mj_model("lift", {"guard_condim": 1})
    name = lambda i: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_PAIR, i) or ""
    dims = {i: int(m.pair_dim[i]) for i in range(m.npair)}
    assert sorted(dims[i] for i in dims if name(i).startswith("guard_")) == [1, 1, 1]
    assert all(dims[i] == 3 for i in dims if not name(i).startswith("guard_"))
    rows = lambda model: mjx.make_data(mjx.put_model(model))._impl.efc_J.shape[0]
    assert (rows(tasks.mj_model("lift")), rows(m)) == (112, 76)
    assert list(tasks.mj_model("wipe", {"guard_condim": 1}).pair_dim) == list(tasks.mj_model("wipe").pair_dim)
    with pytest.raises(ValueError, match=r"physics\['guard_condim'\] = 2; allowed: 1"):
        tasks.mj_model("lift", {"guard_condim": 2})


def test_registry_errors_name_the_field():
    with pytest.raises(ValueError, match="task = 'pour'"):
        tasks.make("pour")
    with pytest.raises(ValueError, match="architecture = 'XX'"):
        tasks.make("lift", arch="XX")
    with pytest.raises(ValueError, match="loop"):
        tasks.make("lift", loop="fast")


# --- Lift's scripted operator --------------------------------------------------------------------------

def test_operator_succeeds_on_95_percent_of_50_seeds(collected):
    _, (_, ts, _) = collected
    success, nan = np.asarray(ts.success), np.asarray(ts.nan)
    assert success.shape == (50,) and not nan.any()
    assert success.mean() >= 0.95, success.mean()


@pytest.mark.slow
def test_operator_succeeds_on_95_percent_of_100_seeds(lift_c, collected):
    fn, (_, ts, _) = collected
    more, _ = fn(episode_keys(50, 50), collect.live_scripts(50, lift_c.horizon))
    success = np.concatenate([np.asarray(ts.success), np.asarray(more.success)])
    nan = np.concatenate([np.asarray(ts.nan), np.asarray(more.nan)])
    assert success.shape == (100,) and not nan.any()
    assert success.mean() >= 0.95, success.mean()


def test_lift_operator_descends_only_when_lined_up_and_turns_to_the_face():
    """The approach funnel (operators.lift_operator): just over the grasp point, the operator descends when
    the gripper is on a face of the cube and rises, turning towards the face, when it is 20° off."""
    op = operators.lift_operator(hesitation=0.0)
    s = op.init(jax.random.key(0))
    cube = jnp.array([0.0, 0.0, 0.821])
    ee = cube + jnp.array([0.0, 0.0, 0.025])  # too high to close, under every approach height drawn
    s = s._replace(prev_ee=ee, timer=jnp.int32(30))  # at rest, the initial sideways offset decayed

    def command(yaw):
        quat = spatial.quat_mul(spatial.yaw_quat(jnp.float32(yaw)), lift.Q_DOWN)
        s_q = s._replace(prev_quat=quat)
        obs = {"ee_pos": ee, "ee_quat": quat, "cube_pos": cube, "cube_quat": jnp.array([1.0, 0, 0, 0]),
               "gripper_to_cube": cube - ee}
        vel, grip, _ = op.step(s_q, obs, jax.random.key(1))
        return np.asarray(vel), float(grip)

    vel, grip = command(0.0)
    assert vel[2] < 0 and abs(vel[5]) < 0.2 and grip < 0  # lined up: down, still open
    vel, grip = command(np.radians(20.0))
    assert vel[2] > 0 and vel[5] < -0.2 and grip < 0      # 20° off: up, turning back
    vel, _ = command(np.radians(-20.0) + np.pi / 2)       # the next face is 20° the other way
    assert vel[2] > 0 and vel[5] > 0.2
