"""Writes the notebooks from the cells below: edit here, then ``python notebooks/build.py --execute``, which
writes them and runs each small (``WAVEJAX_NOTEBOOK_SMALL=1``) so that the committed notebooks carry the
outputs of a run (tests/test_notebooks.py checks both)."""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).parent

SETUP = '''import os

import wavejax  # first: it sets the XLA flags MJX needs on a CPU, which must come before jax is imported
import jax
import jax.numpy as jnp
import numpy as np
import matplotlib.pyplot as plt

SMALL = os.environ.get("WAVEJAX_NOTEBOOK_SMALL", "0") == "1"  # CI runs the notebooks tiny
print("small" if SMALL else "full", "run on", jax.devices()[0])'''

WAVE = [
    new_markdown_cell("""# Wave variables on one degree of freedom

The WaveAction policy does not command a motion or a force: it emits a *wave* `u` into a port, and the
robot sends a wave `v` back. This notebook shows, with wavejax's own functions (`wavejax.wave`), what the
transform is, why its power identity makes a channel passive, what a reflection looks like, and why the
robot-side impedance controller uses a companion damping `d = b`, which reflects nothing (docs/spec.md §1–§2).

For a port with velocity `xd`, force `f` and wave impedance `b > 0`:

    u = (b·xd + f)/sqrt(2b),   v = (b·xd − f)/sqrt(2b),   f·xd = (u² − v²)/2"""),
    new_code_cell(SETUP),
    new_code_cell('''from wavejax import wave

rng = np.random.default_rng(0)
xd, f, b = rng.normal(size=(3, 1000)), 10 * rng.normal(size=(3, 1000)), 75.0
u, v = wave.to_waves(xd, f, b)
xd2, f2 = wave.from_waves(u, v, b)
print("round trip error:", float(jnp.max(jnp.abs(xd2 - xd))), float(jnp.max(jnp.abs(f2 - f))))
p_ports = np.sum(f * xd, axis=0)
p_waves = wave.power(u.T, v.T)
print("power identity, largest |f.xd - (u.u - v.v)/2| [W]:", float(jnp.max(jnp.abs(p_waves - p_ports))))'''),
    new_markdown_cell("""## Reflection at a termination

Terminate the port with a damper `f = d·xd`. An incoming wave `u` sets `xd = sqrt(2b)·u/(b + d)`, and the
wave going back is `v = r·u` with the reflection coefficient `r = (b − d)/(b + d)`: zero exactly when the
damper matches the impedance, `d = b`. Below, `xd` and `f` come from the termination and `v` from
`wave.to_waves`."""),
    new_code_cell('''ds = np.linspace(0.05, 10, 200) * b
u_in = 1.0
xd_t = np.sqrt(2 * b) * u_in / (b + ds)
_, v_t = wave.to_waves(xd_t, ds * xd_t, b)
plt.figure(figsize=(5, 3.2))
plt.plot(ds / b, np.asarray(v_t) / u_in, label="v/u from wave.to_waves")
plt.plot(ds / b, (b - ds) / (b + ds), "--", label="(b - d)/(b + d)")
plt.axvline(1.0, color="k", lw=0.5)
plt.xscale("log"); plt.xlabel("d / b"); plt.ylabel("reflection v / u"); plt.legend(); plt.tight_layout()'''),
    new_markdown_cell("""## Echoes in a delayed channel

A wave channel with a delay of `N` ticks each way, between a master port terminated by `d_m` and a slave
port terminated by `d_s`. The master injects a short pulse. What the slave does not absorb comes back,
is partly reflected at the master, returns again: an echo train that decays by `r_m·r_s` per round trip.
With `d_s = b` the first arrival is absorbed and nothing comes back. The net energy put into the channel
never goes negative: the channel stores and returns energy, it cannot make any (passivity)."""),
    new_code_cell('''N, T, dt = 50, 600, 0.002   # 100 ms delay each way, 1.2 s


def channel(d_m, d_s, b=b):
    def step(carry, t):
        to_slave, to_master, e_master = carry          # wave pipes (N,) each way, energy out of the master
        pulse = jnp.where(t < 20, 1.0, 0.0)            # what the master's operator injects [sqrt(W)]
        v_m = to_master[0]                               # wave arriving at the master
        # master port: the pulse plus the damper's reflection of what arrives
        u_m = pulse + (b - d_m) / (b + d_m) * v_m
        u_s = to_slave[0]                                # wave arriving at the slave
        xd_s = jnp.sqrt(2 * b) * u_s / (b + d_s)         # damper termination at the slave
        _, v_s = wave.to_waves(xd_s, d_s * xd_s, b)
        e_master = e_master + wave.power(jnp.atleast_1d(u_m), jnp.atleast_1d(v_m)) * dt
        to_slave = jnp.concatenate([to_slave[1:], u_m[None]])
        to_master = jnp.concatenate([to_master[1:], v_s[None]])
        return (to_slave, to_master, e_master), (u_m, v_m, u_s, v_s, e_master)

    z = jnp.zeros(N)
    _, out = jax.lax.scan(step, (z, z, 0.0), jnp.arange(T))
    return [np.asarray(o) for o in out]


t_ms = np.arange(T) * dt * 1e3
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2), sharey=True)
for ax, (d_m, d_s, name) in zip(axes, [(b / 4, b / 4, "d_m = d_s = b/4"), (b / 4, 4 * b, "d_m = b/4, d_s = 4b"),
                                      (b / 4, b, "d_m = b/4, d_s = b (matched)")]):
    u_m, v_m, u_s, v_s, e = channel(d_m, d_s)
    ax.plot(t_ms, u_s, label="u arriving at the slave")
    ax.plot(t_ms, v_m, label="v arriving at the master")
    ax.set_title(name, fontsize=9); ax.set_xlabel("t [ms]")
    print(f"{name:28s} energy into the channel at the end {float(e[-1]):.4f} J, "
          f"least along the way {float(e.min()):.4f} J (>= 0: passive)")
axes[0].set_ylabel("wave [sqrt(W)]"); axes[0].legend(fontsize=8); plt.tight_layout()'''),
    new_markdown_cell("""## Why the robot's controller uses d = b

On the robot (docs/spec.md §2), the wave `u_r` sets the reference velocity through an impedance controller with
companion damping `d`: in closed form `xd_r = (sqrt(2b)·u_r + c·xd_e − k·(x_r − x_e))/(b + c + d)`, and the
reflected wave is `v_r = sqrt(2b)·xd_r − u_r`. Below, a 1-DoF mass [1 kg] under that controller (k = 150,
damping D = 75 on its measured velocity, as published) receives a held wave of 1 sqrt(W), the way a WA
policy holds its action over a 20 Hz step.

Two parts of `v_r` are worth telling apart:

* **the echo.** The instant a wave arrives, the spring `k·(x_r − x_e)` has not moved yet and the port looks
  like the damper `d`: `v_r` jumps by `(b − d)/(b + d)·u_r`. With `d = b` none of a step in the policy's
  wave is bounced straight back.
* **the load.** Once the mass moves steadily, the spring holds the force the damping `D` demands, the port
  is terminated by `d + D`, and `v_r → (b − d − D)/(b + d + D)·u_r` at a speed `sqrt(2b)·u/(b + d + D)`
  (docs/spec.md §8's `sqrt(2b)·u/(2b + D)` for `d = b`). That part is information, not an echo: the reaction the
  policy observes (`prev_v`) reports what the robot is pushing against."""),
    new_code_cell('''D = 75.0


def slave(d, b=b, k=150.0, D=D, m=1.0, T=1500):
    def step(carry, t):
        x_r, x_e, xd_e = carry
        u_r = 1.0
        xd_r = (jnp.sqrt(2 * b) * u_r - k * (x_r - x_e)) / (b + d)       # closed form, c = 0
        v_r = jnp.sqrt(2 * b) * xd_r - u_r
        x_r = x_r + xd_r * dt
        F = k * (x_r - x_e) - D * xd_e                                   # wrench applied to the mass
        xd_e = xd_e + F / m * dt
        x_e = x_e + xd_e * dt
        return (x_r, x_e, xd_e), (xd_e, v_r)

    _, (xd_e, v_r) = jax.lax.scan(step, (0.0, 0.0, 0.0), jnp.arange(T))
    return np.asarray(xd_e), np.asarray(v_r)


fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.2))
tt = np.arange(1500) * dt
for d in (0.25 * b, b, 4 * b):
    xd_e, v_r = slave(d)
    a1.plot(tt, xd_e, label=f"d = {d / b:g} b")
    a2.plot(tt, v_r, label=f"d = {d / b:g} b")
    print(f"d = {d / b:4g} b: echo v_r(0) {v_r[0]:+.4f} (predicted {(b - d) / (b + d):+.4f}); steady v_r "
          f"{v_r[-1]:+.4f} (predicted {(b - d - D) / (b + d + D):+.4f}); steady speed {xd_e[-1]:.4f} m/s "
          f"(predicted {np.sqrt(2 * b) / (b + d + D):.4f})")
a1.set_xlabel("t [s]"); a1.set_ylabel("end-effector speed [m/s]"); a1.legend()
a2.set_xlabel("t [s]"); a2.set_ylabel("reflected wave v_r [sqrt(W)]"); a2.legend(); plt.tight_layout()'''),
]

QUICK = [
    new_markdown_cell("""# wavejax quickstart: Lift from wave teleoperation to a sweep

1. make the Lift task and look at it; 2. collect wave-teleoperated demonstrations with the scripted
operator and plot their wave action/reaction and force/motion traces (as in the paper's Figures 3–5);
3. train a small WA policy; 4. evaluate it with a small sweep over the wave impedance b.

Set `WAVEJAX_NOTEBOOK_SMALL=1` for a tiny run (CI runs it so); the default is still sized for a 2-core CPU."""),
    new_code_cell('''import os
import sys

if sys.platform.startswith("linux"):  # offscreen OpenGL for the frame below, read when mujoco is imported
    os.environ.setdefault("MUJOCO_GL", "egl")
''' + SETUP.removeprefix("import os\n") + '''
import tempfile
from pathlib import Path

OUT = Path(os.environ.get("WAVEJAX_NOTEBOOK_OUT") or tempfile.mkdtemp(prefix="wavejax_quickstart_"))
print("writing to", OUT)'''),
    new_markdown_cell("## 1. The Lift task"),
    new_code_cell('''import mujoco
from wavejax import tasks

task = wavejax.make_task("lift", arch="WA")  # backend "auto": the physics in mujoco C on a CPU, MJX on a GPU
print("physics backend:", task.backend)
params = task.default_params()
state = jax.jit(task.reset)(params, jax.random.key(0))
print("observation:", {k: tuple(np.shape(v)) for k, v in state.obs.items()})

# Show it: an offscreen frame if OpenGL (EGL/OSMesa) is available here, else a stick figure from the pose.
m = task.mj_model
d = mujoco.MjData(m)
d.qpos[:] = np.asarray(state.data.qpos)
mujoco.mj_forward(m, d)
cube = d.xpos[m.body("cube").id]
try:
    camera = mujoco.MjvCamera()
    camera.lookat[:] = cube + np.array([-0.1, 0.0, 0.3])
    camera.distance, camera.azimuth, camera.elevation = 1.9, 145.0, -15.0
    with mujoco.Renderer(m, 360, 480) as renderer:
        renderer.update_scene(d, camera=camera)
        frame = renderer.render()
    print(f"rendered a {frame.shape[1]}x{frame.shape[0]} frame offscreen (MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
    plt.imshow(frame); plt.axis("off")
except Exception as e:  # no GL context on this machine
    print(f"offscreen rendering is unavailable here ({type(e).__name__}: {e}); drawing the arm instead")
    arm = d.xpos[[m.body(n).id for n in [f"link{i}" for i in range(8)] + ["hand"]]]
    tcp = d.site_xpos[m.site("tcp").id]
    fig, (a, b_) = plt.subplots(1, 2, figsize=(9, 3.8))
    for ax, (i, j), name in ((a, (0, 2), "side (x-z)"), (b_, (0, 1), "top (x-y)")):
        ax.plot(arm[:, i], arm[:, j], "o-", ms=4, label="Panda links")
        ax.plot(tcp[i], tcp[j], "+", ms=10, mew=2, label="tcp")
        ax.plot(cube[i], cube[j], "s", ms=7, label="cube")
        if j == 2:
            ax.axhline(0.8, color="0.6", lw=1, label="table top")
        ax.set_title(name); ax.set_aspect("equal", adjustable="datalim"); ax.legend(fontsize=7)
    plt.tight_layout()'''),
    new_markdown_cell("""## 2. Wave-teleoperated demonstrations

The scripted operator moves a virtual master device; the master sends waves `u` to the robot's wave
impedance controller, which sends `v` back. Only successful episodes are kept. A batch of episodes is one
jitted, vmapped program (on a CPU, split over one device per core)."""),
    new_code_cell('''import time
from wavejax import data

N_DEMOS = 4 if SMALL else 32
t0 = time.perf_counter()
ds = OUT / "data"
manifest, stats = wavejax.collect_demos("lift", N_DEMOS, ds, arch="WA", seed=0, batch=N_DEMOS, force=True)
arrays, _ = data.load(ds)
print(f"kept {stats.kept} of {stats.attempted} episodes in {time.perf_counter() - t0:.0f} s; mean length "
      f"{arrays['length'].mean():.0f} policy steps")'''),
    new_code_cell('''i = 0
L = int(arrays["length"][i])
t = np.arange(L) * 0.05
fig, axes = plt.subplots(2, 2, figsize=(11, 5.5), sharex=True)
for ax, key, title, unit in ((axes[0, 0], "u", "wave action u (to the robot)", "sqrt(W)"),
                             (axes[0, 1], "v", "wave reaction v (from the robot)", "sqrt(W)"),
                             (axes[1, 0], "xd_e", "end-effector velocity (motion)", "m/s"),
                             (axes[1, 1], "obs/force", "contact force on the hand", "N")):
    x = arrays[key][i, :L, :3]
    for j, c in enumerate("xyz"):
        ax.plot(t, x[:, j], label=c)
    ax.set_title(title, fontsize=9); ax.set_ylabel(unit)
ax2 = axes[1, 1].twinx()
ax2.plot(t, arrays["obs/gripper_qpos"][i, :L, 0], "k:", lw=1)
ax2.set_ylabel("finger [m] (dotted)")
axes[0, 0].legend(fontsize=8)
for ax in axes[1]:
    ax.set_xlabel("t [s]")
plt.suptitle(f"demonstration {i}: reach, grasp, lift", fontsize=10); plt.tight_layout()'''),
    new_markdown_cell("""## 3. Train a small WA policy (behaviour cloning of the waves `u`)

Halfway through training and at its end, the policy is rolled out on fresh environments and a checkpoint
is written; the sweep below compares the two checkpoints."""),
    new_code_cell('''EPOCHS = 2 if SMALL else 20
small_net = dict(layers=1, heads=2, embed=32, hidden=64, context=6) if SMALL else None  # else the "cpu" size
summary = wavejax.train_policy("lift", ds, OUT / "wa", arch="WA", size="cpu", policy=small_net, resume=False,
                               epochs=EPOCHS, eval_every=EPOCHS // 2, eval_envs=2 if SMALL else 10,
                               lr_max=1e-3, lr_min=1e-4, period_epochs=EPOCHS, batch=32 if SMALL else 128,
                               passes=1.0)
h = summary["history"]
plt.figure(figsize=(5, 3))
plt.plot([r["epoch"] for r in h], [r["loss"] for r in h], "o-", label="train")
if "val_loss" in h[0]:
    plt.plot([r["epoch"] for r in h], [r["val_loss"] for r in h], "o-", label="validation")
plt.xlabel("epoch"); plt.ylabel("MSE (normalised)"); plt.yscale("log"); plt.legend(); plt.tight_layout()
print("rollout success by epoch:", {r["epoch"]: r["rollout_success"] for r in h if "rollout_success" in r})
checkpoints = sorted(str(p) for p in (OUT / "wa").glob("epoch_*.ckpt"))  # one only if training stopped early
print("checkpoints:", *checkpoints)'''),
    new_markdown_cell("""## 4. A small sweep: success against b, halfway through training and at its end

The two checkpoints have one network shape, so they are stacked on a `checkpoint` axis and the whole grid
is one jitted, batched computation; every grid point runs the same environments. `wavejax sweep` does the
same from the command line."""),
    new_code_cell('''from IPython.display import Image, display
from wavejax import sweep

if SMALL:
    res = wavejax.sweep_checkpoints(checkpoints, axes=(("gains.b", (50.0, 75.0)),), seeds=2, envs=1, horizon=10)
else:
    res = wavejax.sweep_checkpoints(checkpoints, axes=(("gains.b", (25.0, 75.0, 150.0)),), seeds=2, envs=5)
run = res["runs"][0]
print(f"{run['rollouts']} rollouts: compile {run['compile_seconds']} s, run {run['seconds']} s")
for r in res["rows"]:
    r["checkpoint"] = Path(r["checkpoint"]).stem
print(sweep.to_csv(res["rows"]))
sweep.plot(res["rows"], res["axes"], OUT / "sweep.png", "Lift WA (quickstart policy)")
display(Image(filename=OUT / "sweep.png"))'''),
]


def notebook(cells):
    """The notebook of ``cells``, with stable cell ids so that rebuilding changes only what was edited."""
    for i, cell in enumerate(cells):
        cell["id"] = f"cell-{i:02d}"
    return new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                              "language": "python"}})


NOTEBOOKS = {"wave_variables.ipynb": WAVE, "quickstart.ipynb": QUICK}

def execute(name: str) -> None:
    """Run ``notebooks/<name>`` small in a kernel of its own and write it back with its outputs."""
    import os
    import tempfile

    import nbclient

    nb = nbformat.read(HERE / name, as_version=4)
    out = Path(tempfile.mkdtemp(prefix="wavejax_notebook_"))
    env = dict(os.environ, WAVEJAX_NOTEBOOK_SMALL="1", WAVEJAX_NOTEBOOK_OUT=str(out),
               PYTHONPATH=os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")]))
    nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(out)}}).execute(env=env)
    nbformat.write(nb, HERE / name)


if __name__ == "__main__":
    import sys

    for name, cells in NOTEBOOKS.items():
        nbformat.write(notebook(cells), HERE / name)
        if "--execute" in sys.argv[1:]:
            execute(name)
            print("executed", name)
