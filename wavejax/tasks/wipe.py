"""Wipe: wipe a dirty table with a rectangular tool (docs/spec.md §5.4).

Randomised per episode (:func:`default_ranges`): 100 blobs of dirt laid as one random path
(:func:`sample_path`), the table's sliding and torsional friction with the tool, and the arm's joints.

The blobs are task state, not geoms: :class:`WipeState` holds the wiped mask, updated after every 500 Hz
tick (vectorised over the blobs, a few hundred flops, so there is no reason to check less often and miss a
brief press). A blob is wiped on a tick when the tool touches the table (contact force over
``CONTACT_FORCE``) and its bottom face has been pushed through the blob (:func:`under_face`).

The episode fails early when any other part of the arm reaches the table top (a geometric test: those geoms
have no contact pairs) or the low-passed contact force exceeds ``MAX_FORCE``. Success: every blob wiped.
Reward: the proportion wiped. Task observation: robosuite's condensed one.

Friction: the tool-table contact is an explicit ``<pair>``, and MJX takes a pair's friction from
``pair_friction``, never from ``geom_friction``; :func:`make_spec`'s ``episode_model`` writes the sampled
values there, so under ``vmap`` each environment's contact uses its own.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from wavejax import robot as robot_lib
from wavejax.controllers import DT
from wavejax.tasks.base import TaskSpec

SCENE = "wipe.xml"
TOOL = "wiping_tool.xml"
TABLE_TOP = 0.9           # [m]
TABLE_HALF = (0.25, 0.4)  # half-extent of the table top in x and y [m]
N_BLOBS = 100
BLOB_RADIUS = 0.02        # robosuite's line width 0.04 m is the blob diameter
BLOB_THICKNESS = 0.002    # [m]
CONTACT_FORCE = 1.0       # contact flag threshold on the tool's contact force [N] (robosuite's)
MAX_FORCE = 60.0          # contact force that ends the episode [N], on the low-passed force
FORCE_TAU = 0.05          # time constant of that low-pass [s]: one policy step, so a 2 ms impact spike alone
                          # does not end the episode (robosuite reads its wrist sensor once per policy step)
PATH_RETRIES = 10         # heading resamples before a step that would leave the area turns to the centre


class Ranges(NamedTuple):
    coverage: jax.Array       # () fraction of the table's half-extents the path may cover
    line_width: jax.Array     # () margin kept from the covered area's edge is half of this [m]
    path_step: jax.Array      # () distance between consecutive blobs [m]
    turn_prob: jax.Array      # () probability of a heading change per step
    turn_sd: jax.Array        # () sd of a heading change [rad]
    friction_base: jax.Array  # (2,) sliding, torsional friction before the sampled excess
    friction_sd: jax.Array    # (2,) sd of the normal whose positive part is added
    joint_noise: jax.Array    # () sd of the initial joint noise [rad]


class Episode(NamedTuple):
    blobs: jax.Array          # (N_BLOBS, 2) blob centres on the table top, in path order [m]
    friction: jax.Array       # (5,) tool-table pair friction: sliding x2, torsional, rolling x2


class WipeState(NamedTuple):
    wiped: jax.Array          # (N_BLOBS,) bool
    contact: jax.Array        # () bool: the tool touched the table on the last tick
    arm_touch: jax.Array      # () bool: some part of the arm other than the tool reached the table
    force: jax.Array          # () contact force on the tool, low-passed with FORCE_TAU [N]
    overforce: jax.Array      # () bool: the low-passed force exceeded MAX_FORCE on some tick
    max_force: jax.Array      # () largest low-passed contact force so far [N]


def default_ranges() -> Ranges:
    return Ranges(coverage=jnp.float32(0.6), line_width=jnp.float32(2 * BLOB_RADIUS),
                  path_step=jnp.float32(0.005), turn_prob=jnp.float32(0.3), turn_sd=jnp.float32(0.5),
                  friction_base=jnp.array([0.03, 0.005], jnp.float32),
                  friction_sd=jnp.array([0.3, 0.05], jnp.float32), joint_noise=jnp.float32(0.02))


def path_limit(r: Ranges) -> jax.Array:
    """(2,) half-extent in x and y of the area the blob centres stay strictly inside [m]."""
    return jnp.asarray(TABLE_HALF, jnp.float32) * r.coverage - r.line_width / 2


def sample_path(r: Ranges, key) -> jax.Array:
    """(N_BLOBS, 2) one random path of blob centres (robosuite's WipeArena, vectorised).

    Heading h moves a step along (sin h, cos h). A step that would leave the area is re-turned by
    N(0, turn_sd) up to ``PATH_RETRIES`` times; if it is still outside, it heads for the table centre,
    which from inside the (convex, centred) area always stays inside.
    """
    k_start, k_head, k_steps = jax.random.split(key, 3)
    lim = path_limit(r)
    start = jax.random.uniform(k_start, (2,), minval=-lim, maxval=lim)
    heading = jax.random.uniform(k_head, (), minval=-jnp.pi, maxval=jnp.pi)
    direction = lambda h: jnp.stack([jnp.sin(h), jnp.cos(h)])
    outside = lambda p: jnp.any(jnp.abs(p) >= lim)

    def step(carry, k):
        pos, h = carry
        k_turn, k_amount, k_retry = jax.random.split(k, 3)
        h = h + jnp.where(jax.random.uniform(k_turn) < r.turn_prob, r.turn_sd * jax.random.normal(k_amount), 0.0)

        def retry(i, h):
            bad = outside(pos + r.path_step * direction(h))
            return jnp.where(bad, h + r.turn_sd * jax.random.normal(jax.random.fold_in(k_retry, i)), h)

        h = jax.lax.fori_loop(0, PATH_RETRIES, retry, h)
        h = jnp.where(outside(pos + r.path_step * direction(h)), jnp.arctan2(-pos[0], -pos[1]), h)
        pos = pos + r.path_step * direction(h)
        return (pos, h), pos

    _, rest = jax.lax.scan(step, (start, heading), jax.random.split(k_steps, N_BLOBS - 1))
    return jnp.concatenate([start[None], rest], axis=0)


def under_face(blobs: jax.Array, face_pos: jax.Array, face_mat: jax.Array, half: jax.Array) -> jax.Array:
    """(N,) bool: the blob's centre lies in the tool's footprint and its top is at or above the face there.

    Args:
      blobs: (N, 2) blob centres [m].
      face_pos: (3,) centre of the tool's bottom face (the TCP) [m].
      face_mat: (3, 3) its orientation; local z points out of the face (down when wiping).
      half: (2,) half-length and half-width of the face [m].
    """
    top = jnp.concatenate([blobs, jnp.full(blobs.shape[:-1] + (1,), TABLE_TOP + BLOB_THICKNESS)], -1)
    local = (top - face_pos) @ face_mat          # rows: R^T (p - c)
    inside = jnp.all(jnp.abs(local[:, :2]) <= half, axis=-1)
    # local z grows out of the face: a blob top above (behind) the face plane has local z <= 0.
    return inside & (local[:, 2] <= 0.0)


def _arm_geoms(mj_model: mujoco.MjModel, rb: robot_lib.Robot):
    """Ids and types of the arm's geoms that are not part of the tool (for the table test)."""
    in_robot = mj_model.body_rootid[mj_model.geom_bodyid] == rb.root_body
    ids = np.flatnonzero(in_robot & ~rb.robot_geoms)
    types = mj_model.geom_type[ids]
    g = mujoco.mjtGeom
    known = {int(t) for t in (g.mjGEOM_CAPSULE, g.mjGEOM_CYLINDER, g.mjGEOM_BOX, g.mjGEOM_SPHERE)}
    bad = [int(t) for t in types if int(t) not in known]
    if bad:
        raise ValueError(f"arm geom types {bad} have no table test; allowed: capsule, cylinder, box, sphere")
    return ids, types


def make_spec(mj_model: mujoco.MjModel, horizon: int = 1000) -> TaskSpec:
    """The Wipe hooks; ``horizon`` is robosuite's Wipe default (1000 policy steps, 50 s)."""
    rb = robot_lib.make_robot(mj_model)
    pair = mj_model.pair("tool_table").id
    tool_geom = mj_model.geom("tool_box").id
    tcp = rb.tcp_site
    half = jnp.asarray(mj_model.geom_size[tool_geom, :2], jnp.float32)
    rolling = jnp.asarray(mj_model.pair_friction[pair, 3:], jnp.float32)
    arm_ids, arm_types = _arm_geoms(mj_model, rb)
    size = jnp.asarray(mj_model.geom_size[arm_ids], jnp.float32)
    is_capsule = jnp.asarray(arm_types == mujoco.mjtGeom.mjGEOM_CAPSULE)
    is_cylinder = jnp.asarray(arm_types == mujoco.mjtGeom.mjGEOM_CYLINDER)
    is_box = jnp.asarray(arm_types == mujoco.mjtGeom.mjGEOM_BOX)

    def arm_on_table(d) -> jax.Array:
        # Lowest point of each geom: capsule (radius r, half-length h) z - |R_zz| h - r; cylinder
        # z - |R_zz| h - r sqrt(1 - R_zz^2); box (half-sizes s) z - sum_i |R_zi| s_i; sphere z - r.
        pos = d.geom_xpos[arm_ids]
        rz = d.geom_xmat[arm_ids].reshape(-1, 3, 3)[:, 2, :]   # z components of the local axes
        r, h = size[:, 0], size[:, 1]
        round_part = jnp.where(is_cylinder, r * jnp.sqrt(jnp.maximum(0.0, 1.0 - rz[:, 2] ** 2)), r)
        drop = jnp.where(is_capsule | is_cylinder, jnp.abs(rz[:, 2]) * h + round_part, r)
        drop = jnp.where(is_box, jnp.sum(jnp.abs(rz) * size, axis=-1), drop)
        over = jnp.all(jnp.abs(pos[:, :2]) <= jnp.asarray(TABLE_HALF), axis=-1)
        return jnp.any(over & (pos[:, 2] - drop <= TABLE_TOP))

    def sample_episode(r: Ranges, key) -> Episode:
        k_path, k_fric = jax.random.split(key)
        # (5,) pair friction: sliding base + max(0, N(0, sd)) twice, torsional likewise, then the scene's rolling
        slide, torsion = r.friction_base + jnp.maximum(0.0, r.friction_sd * jax.random.normal(k_fric, (2,)))
        friction = jnp.concatenate([jnp.stack([slide, slide, torsion]), rolling])
        return Episode(blobs=sample_path(r, k_path), friction=friction)

    def episode_model(m, ep: Episode):
        return m.replace(pair_friction=m.pair_friction.at[pair].set(ep.friction))

    def initial_qpos(qpos0, ep: Episode, q_arm):
        return qpos0.at[:7].set(q_arm)

    def init_task(m, d, ep: Episode) -> WipeState:
        return WipeState(wiped=jnp.zeros(N_BLOBS, bool), contact=jnp.bool_(False), arm_touch=arm_on_table(d),
                         force=jnp.float32(0.0), overforce=jnp.bool_(False), max_force=jnp.float32(0.0))

    def update_task(m, d, ep: Episode, s: WipeState) -> WipeState:
        force = jnp.linalg.norm(robot_lib.contact_wrench(m, rb, d)[:3])  # on the tool [N]
        contact = force > CONTACT_FORCE
        pressed = contact & under_face(ep.blobs, d.site_xpos[tcp], d.site_xmat[tcp].reshape(3, 3), half)
        smooth = s.force + (force - s.force) * (DT / FORCE_TAU)
        return WipeState(wiped=s.wiped | pressed, contact=contact, arm_touch=s.arm_touch | arm_on_table(d),
                         force=smooth, overforce=s.overforce | (smooth > MAX_FORCE),
                         max_force=jnp.maximum(s.max_force, smooth))

    def observe(m, d, ep: Episode, s: WipeState):
        remaining = ~s.wiped
        n = jnp.sum(remaining)
        # (N_BLOBS, 3) blob centres, half the thickness over the table top [m]
        pos = jnp.concatenate([ep.blobs, jnp.full((N_BLOBS, 1), TABLE_TOP + BLOB_THICKNESS / 2)], -1)
        centroid = jnp.sum(pos * remaining[:, None], 0) / jnp.maximum(n, 1)
        radius = jnp.max(jnp.where(remaining, jnp.linalg.norm(pos - centroid, axis=-1), 0.0))
        return {
            "wipe_centroid": centroid,
            "wipe_radius": radius[None],
            "tool_to_centroid": jnp.where(n > 0, centroid - d.site_xpos[tcp], 0.0),
            "proportion_wiped": jnp.mean(s.wiped.astype(jnp.float32))[None],
            "contact": s.contact.astype(jnp.float32)[None],
        }

    def evaluate(m, d, ep: Episode, s: WipeState):
        return jnp.all(s.wiped), jnp.mean(s.wiped.astype(jnp.float32)), s.arm_touch | s.overforce

    return TaskSpec(name="wipe", horizon=horizon, has_gripper=False, default_ranges=default_ranges,
                    sample_episode=sample_episode, episode_model=episode_model, initial_qpos=initial_qpos,
                    observe=observe, evaluate=evaluate, init_task=init_task, update_task=update_task)


# --- pictures ---------------------------------------------------------------------------------------

def render_model() -> tuple[mujoco.MjModel, np.ndarray]:
    """A copy of the Wipe scene with ``N_BLOBS`` visual blob geoms, for rendering only.

    The simulated model has no blob geoms (they would cost MJX kinematics every tick); this one has the
    same joints, so a simulated ``qpos`` drives it. Returns (model, blob geom ids (N_BLOBS,)).
    """
    spec = robot_lib.tool_spec(SCENE, TOOL)
    for i in range(N_BLOBS):
        spec.worldbody.add_geom(name=f"blob{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                size=[BLOB_RADIUS, BLOB_THICKNESS / 2, 0], pos=[0, 0, TABLE_TOP + BLOB_THICKNESS / 2],
                                rgba=[0.45, 0.3, 0.1, 1.0], contype=0, conaffinity=0, group=2)
    m = spec.compile()
    return m, np.array([m.geom(f"blob{i}").id for i in range(N_BLOBS)])


def paint(m: mujoco.MjModel, d: mujoco.MjData, blob_ids: np.ndarray, qpos, blobs, wiped) -> None:
    """Write one environment's state into a :func:`render_model` copy: arm pose, blob places, and the
    wiped blobs made transparent. Mutates ``m`` and ``d`` (copies made for rendering) and runs forward."""
    m.geom_pos[blob_ids, :2] = np.asarray(blobs)
    m.geom_rgba[blob_ids, 3] = np.where(np.asarray(wiped), 0.0, 1.0)
    d.qpos[:] = np.asarray(qpos)[: m.nq]
    mujoco.mj_forward(m, d)
