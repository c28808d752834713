"""Behaviour cloning (docs/spec.md §6): a jitted epoch of AdamW steps over shuffled examples, validation loss,
periodic in-graph rollouts, early stopping, checkpoints, and exact resume.

An example is a window of ``context`` steps ending at a demonstration's step, for the paper's window
attention, or a whole demonstration for the stream attention (:func:`examples`).

Randomness is a pure function of (seed, epoch), and the optimiser state carries its step count, so a run
resumed from a checkpoint continues to the same result as an uninterrupted one.

Data parallelism: each step's batch of examples is split over a 1-D mesh of local devices (axis
:data:`DATA_AXIS`) with ``shard_map``; params and optimiser state are replicated, and the per-device
gradients are summed with ``psum``. Every example's dropout key is drawn from the step's key before the
split, so a run gives the same result on any device count, up to the order of float reductions.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wavejax import architectures, checkpoint, config, data, evaluate, optim, parallel, policy, rollout, tasks
from wavejax.config import TrainConfig
from wavejax.policy import PolicyConfig


class Hyper(NamedTuple):
    """The hyperparameters a scan vmaps over: traced values, not static config."""

    lr_max: jax.Array
    lr_min: jax.Array
    weight_decay: jax.Array
    dropout: jax.Array


def hyper(tcfg: TrainConfig, pcfg: PolicyConfig) -> Hyper:
    """The traced view of the configs' scanned values: the one place they are read for training."""
    return Hyper(tcfg.schedule.lr_max, tcfg.schedule.lr_min, tcfg.optim.weight_decay, pcfg.dropout)


def masked_mse(pred, target, mask, count=None):
    """Mean squared error over masked-in positions: pred/target (B, C, A), mask (B, C); divided by ``count``
    positions (``sum(mask)`` if None; a data-parallel shard passes its whole batch's)."""
    err = jnp.sum(jnp.square(pred - target), -1) * mask
    return jnp.sum(err) / (jnp.maximum(jnp.sum(mask) if count is None else count, 1.0) * pred.shape[-1])


def examples(pcfg: PolicyConfig, seq: data.Sequences) -> jax.Array:
    """The training examples of ``seq`` as (E, 2) int32 (demo, end step): for the window attention a window
    ends at every real step (``seq.index``); for the stream attention each demonstration is one example,
    whole (its end step is its last)."""
    if pcfg.attention == "stream":
        return jnp.stack([jnp.arange(seq.length.shape[0], dtype=jnp.int32), seq.length - 1], -1)
    return seq.index


def example(pcfg: PolicyConfig, seq: data.Sequences, i, length: int | None = None):
    """(obs, act, mask) of example ``i`` = (demo, end step): ``data.window``, or ``data.episode`` padded or
    cut to ``length`` steps (static; None: the longest demonstration's)."""
    if pcfg.attention == "stream":
        return data.episode(seq, i[0], length)
    if length is not None:
        raise ValueError(f"example: length = {length} is for the stream attention; a window is context long")
    return data.window(seq, i[0], i[1], pcfg.context)


def predict(pcfg: PolicyConfig, params, seq: data.Sequences, idx, keys=None, train: bool = False, dropout=None,
            length: int | None = None):
    """The network's actions at examples ``idx`` (B, 2) = (demo, end step), with dropout keys ``keys`` (B,)
    when ``train``: (pred, target, mask), pred and target (B, C, A) in normalised action units, mask (B, C)
    (:func:`example`, which ``length`` is passed to)."""
    obs, act, mask = jax.vmap(lambda i: example(pcfg, seq, i, length))(idx)
    pred = jax.vmap(lambda o, m, k: policy.apply(pcfg, params, o, m, k, train, dropout))(obs, mask, keys)
    return pred, policy.normalize_actions(params, act, obs), mask.astype(jnp.float32)


def example_loss(pcfg: PolicyConfig, params, seq: data.Sequences, idx, keys, train: bool, dropout=None,
                 axis: str | None = None, length: int | None = None, count: float | None = None):
    """Loss of examples ``idx`` (B, 2) = (demo, end step) with dropout keys ``keys`` (B,), in normalised
    action units (:func:`predict`), over ``count`` positions (:func:`masked_mse`).

    ``axis``: inside ``shard_map``, the mesh axis the examples are split over; the result is then this
    shard's share of the batch's loss, so that the shards' losses and gradients sum to the batch's.
    """
    pred, target, mask = predict(pcfg, params, seq, idx, keys, train, dropout, length)
    if count is None and axis is not None:
        count = jax.lax.psum(jnp.sum(mask), axis)
    return masked_mse(pred, target, mask, count)


#: the mesh axis that each step's examples are split over.
DATA_AXIS = "data"


def data_devices(tcfg: TrainConfig) -> int:
    """How many local devices each step's batch is split over: ``schedule.devices`` if set, else the most that
    divide ``schedule.batch`` (``batch = 300`` on 8 devices uses 6)."""
    local, devices = jax.local_device_count(), tcfg.schedule.devices
    if devices > local:
        raise ValueError(f"TrainConfig.schedule.devices = {devices}, but there are {local} local devices "
                         "(on a CPU, WAVEJAX_CPU_DEVICES sets how many; see wavejax.env)")
    return devices or parallel.most_dividing(tcfg.schedule.batch)


def data_mesh(tcfg: TrainConfig) -> jax.sharding.Mesh | None:
    """The 1-D mesh (axis :data:`DATA_AXIS`) of the first :func:`data_devices` local devices; None for
    one device, which runs unsharded."""
    return parallel.mesh(data_devices(tcfg), DATA_AXIS)


def loss_and_grad(pcfg: PolicyConfig, seq: data.Sequences, params, idx, key, dropout=None, mesh=None,
                  length: int | None = None, count: float | None = None):
    """Training loss of the examples ``idx`` (B, 2) and its gradient with respect to ``params``, one dropout
    key per example drawn from ``key`` (``length``, ``count``: :func:`example_loss`); data-parallel over a
    ``mesh`` as the module docstring says."""
    keys = jax.random.split(key, idx.shape[0])

    def grad(params, idx, keys, seq, axis=None):
        loss = lambda p: example_loss(pcfg, p, seq, idx, keys, True, dropout, axis, length, count)  # noqa: E731
        return jax.value_and_grad(loss)(params)

    if mesh is None:
        return grad(params, idx, keys, seq)
    shard = lambda *args: jax.lax.psum(grad(*args, DATA_AXIS), DATA_AXIS)  # noqa: E731
    P = jax.sharding.PartitionSpec
    return jax.shard_map(shard, mesh=mesh, in_specs=(P(), P(DATA_AXIS), P(DATA_AXIS), P()), out_specs=P(),
                         check_vma=False)(params, idx, keys, seq)


def steps_per_epoch(tcfg: TrainConfig, n_examples: int) -> int:
    return max(1, math.ceil(tcfg.schedule.passes * n_examples / tcfg.schedule.batch))


def length_groups(lengths, groups: int, least: int) -> list[np.ndarray]:
    """Indices into ``lengths`` (N,) split into ``groups`` groups of consecutive lengths, each of at least
    ``least`` members, that minimise the padded work ``sum(len(group) * max(lengths[group]))``; shortest
    group first, each group's indices in ascending order. Exact (dynamic programming over the sorted
    lengths, O(groups · N²))."""
    lengths = np.asarray(lengths)
    n = lengths.shape[0]
    if groups * least > n:
        raise ValueError(f"{groups} groups of at least {least} need {groups * least} members; there are {n}")
    order = np.argsort(lengths, kind="stable")
    sorted_len = lengths[order]
    cost = np.full((groups + 1, n + 1), np.inf)
    cost[0, 0] = 0.0
    cut = np.zeros((groups + 1, n + 1), np.int64)
    for g in range(1, groups + 1):
        for end in range(g * least, n + 1):  # the g-th group is [start, end) of the sorted lengths
            start = np.arange((g - 1) * least, end - least + 1)
            c = cost[g - 1, start] + (end - start) * sorted_len[end - 1]
            best = int(np.argmin(c))
            cost[g, end], cut[g, end] = c[best], start[best]
    bounds = [n]
    for g in range(groups, 0, -1):
        bounds.append(int(cut[g, bounds[-1]]))
    bounds = bounds[::-1]
    return [np.sort(order[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


class EpochPlan(NamedTuple):
    """Where each step of an epoch draws its batch from; static, fixed by the config and the dataset.

    Attributes:
      groups: per group, the indices into :func:`examples` its batches are drawn from.
      lengths: per group, the steps its examples are padded or cut to (``example``; None: as stored).
      steps_per_group: how many steps draw from each group.
      rows: (steps,) the epoch's steps in order, as indices into the groups' batches stacked group by
        group; each group's steps are spread evenly over the epoch.
      count: the positions each step's squared errors are divided by (``example_loss``); None: its own.
    """

    groups: tuple
    lengths: tuple
    steps_per_group: tuple
    rows: np.ndarray
    count: float | None

    @property
    def steps(self) -> int:
        return int(self.rows.shape[0])

    @property
    def step_group(self) -> np.ndarray:
        """(steps,) the group each step draws from."""
        return np.repeat(np.arange(len(self.groups)), self.steps_per_group)[self.rows]


def epoch_plan(tcfg: TrainConfig, pcfg: PolicyConfig, seq: data.Sequences, steps: int | None = None) -> EpochPlan:
    """The :class:`EpochPlan` of training ``seq``: one group of every example for ``length_buckets = 1``,
    with ``steps`` steps (None: :func:`steps_per_epoch`).

    With ``length_buckets = k > 1`` (the stream attention only), the demonstrations are split into the k
    groups of similar length that pad least (:func:`length_groups`), group g taking ``ceil(passes · n_g /
    batch)`` steps. Every step's loss is then divided by ``batch`` times the mean demonstration length, so that
    a step of short demonstrations does not weigh as much as one of long ones.
    """
    n, k, batch = int(examples(pcfg, seq).shape[0]), tcfg.data.length_buckets, tcfg.schedule.batch
    if k == 1:
        steps = steps_per_epoch(tcfg, n) if steps is None else steps
        return EpochPlan((np.arange(n),), (None,), (steps,), np.arange(steps), None)
    if pcfg.attention != "stream":
        raise ValueError(f"TrainConfig.data.length_buckets = {k} groups demonstrations by length for the stream "
                         f"attention; attention = {pcfg.attention!r} trains on windows of one length: use 1")
    if steps is not None:
        raise ValueError(f"epoch_plan: steps = {steps} is for one group; length_buckets = {k} sets its own")
    lengths = np.asarray(seq.length)
    if k * batch > n:
        raise ValueError(f"TrainConfig.data.length_buckets = {k} needs at least length_buckets × batch = "
                         f"{k * batch} training demonstrations (batch = {batch}); there are {n}")
    groups = length_groups(lengths, k, batch)
    per = tuple(steps_per_epoch(tcfg, len(g)) for g in groups)
    position = np.concatenate([(np.arange(c) + 0.5) / c for c in per])
    rows = np.argsort(position, kind="stable")
    return EpochPlan(tuple(groups), tuple(int(lengths[g].max()) for g in groups), per, rows,
                     float(batch * lengths.mean()))


def epoch_step(pcfg: PolicyConfig, tcfg: TrainConfig, seq: data.Sequences, plan: EpochPlan, params, opt, key,
               hp: Hyper, mesh=None):
    """One epoch of AdamW steps over shuffled examples, as ``plan`` lays them out:
    ``-> (params, opt_state, metrics)``.

    Pure and written for one model; ``hp`` (:func:`hyper`) may be traced, so a scan vmaps this over models;
    ``mesh``: see :func:`loss_and_grad`. A step's group does not depend on ``key``, so under vmap its
    ``lax.switch`` stays one branch.
    """
    index, steps, batch = examples(pcfg, seq), plan.steps, tcfg.schedule.batch

    # one branch a group, each cutting its examples to that group's length (a single group is called directly)
    branches = [functools.partial(loss_and_grad, pcfg, seq, dropout=hp.dropout, mesh=mesh, length=n, count=plan.count)
                for n in plan.lengths]

    def train_step(carry, args):
        params, opt = carry
        idx, key, group = args
        loss, grads = jax.lax.switch(group, branches, params, idx, key)
        # Normalisation statistics are data, not weights: never updated.
        grads["norm"] = jax.tree.map(jnp.zeros_like, grads["norm"])
        lr = optim.cosine_warm_restarts(opt.step, steps, hp.lr_max, hp.lr_min, tcfg.schedule.period_epochs)
        norm = params["norm"]
        params, opt, gnorm = optim.update(tcfg.optim, opt, params, grads, lr, hp.weight_decay)
        params["norm"] = norm
        return (params, opt), {"loss": loss, "lr": lr, "grad_norm": gnorm}

    k_perm, k_drop = jax.random.split(key)
    group_keys = [k_perm] if len(plan.groups) == 1 else jax.random.split(k_perm, len(plan.groups))
    batches = []
    for members, n_steps, group_key in zip(plan.groups, plan.steps_per_group, group_keys):
        W, drawn = len(members), n_steps * batch
        perms = jax.vmap(lambda k: jax.random.permutation(k, W))(jax.random.split(group_key, math.ceil(drawn / W)))
        batches.append(jnp.asarray(members)[perms.reshape(-1)[:drawn].reshape(n_steps, batch)])
    order = jnp.concatenate(batches)[plan.rows]
    (params, opt), m = jax.lax.scan(
        train_step, (params, opt), (index[order], jax.random.split(k_drop, steps), jnp.asarray(plan.step_group)))
    return params, opt, jax.tree.map(jnp.mean, m) | {"lr_last": m["lr"][-1]}


def make_epoch_fn(pcfg: PolicyConfig, tcfg: TrainConfig, seq: data.Sequences, plan: EpochPlan):
    """Jitted :func:`epoch_step` ``(params, opt_state, key) -> (params, opt_state, metrics)``, data-parallel
    over :func:`data_devices` devices. The dataset and :func:`hyper` are arguments of the program, not
    constants in it, so runs that differ only in them (a learning rate, another split's values) share it."""
    mesh = data_mesh(tcfg)
    hp = Hyper(*(jnp.asarray(x, jnp.float32) for x in hyper(tcfg, pcfg)))
    hp, seq = parallel.replicate((hp, seq), mesh)
    fn = parallel.jit_on(lambda params, opt, key, hp, seq: epoch_step(pcfg, tcfg, seq, plan, params, opt, key, hp, mesh),
                         mesh)
    def epoch(params, opt, key):
        return fn(params, opt, key, hp, seq)

    epoch._cache_size = fn._cache_size  # the compiled programs, which a test counts
    return epoch


def make_val_fn(pcfg: PolicyConfig, seq: data.Sequences, batch: int):
    """Jitted ``params -> validation loss`` over every example of ``seq`` (without dropout), ``batch`` at once."""
    index = np.asarray(examples(pcfg, seq))
    W = index.shape[0]
    n = math.ceil(W / batch)
    idx = np.concatenate([index, np.zeros((n * batch - W, 2), np.int32)]).reshape(n, batch, 2)
    real = (np.arange(n * batch) < W).reshape(n, batch, 1)  # not the padding that fills the last batch

    @jax.jit
    def val(params, seq):
        pred, target, mask = jax.lax.map(lambda i: predict(pcfg, params, seq, i), jnp.asarray(idx))
        return masked_mse(pred, target, mask * real)

    return lambda params: val(params, seq)


def task_for(tcfg: TrainConfig, backend: str = "auto"):
    """The task ``tcfg`` trains and evaluates on, with its solver overrides, on ``backend``."""
    return tasks.make(tcfg.task, arch=tcfg.arch, physics=tasks.parse_physics(tcfg.evaluation.physics), backend=backend)


def prepare(tcfg: TrainConfig, pcfg: PolicyConfig, backend: str = "auto"):
    """Load the dataset, split it by demonstration, and complete the configs (the policy's for the task,
    ``evaluation.physics`` from the manifest where empty): ``-> (tcfg, task, pcfg, seq_train, seq_val, norm,
    manifest)``."""
    dataset = tcfg.data.dataset
    arrays, manifest = data.load(dataset)
    if not tcfg.evaluation.physics:
        tcfg = config.replace(tcfg, physics=tasks.physics_text(manifest.get("physics")))
    if manifest.get("task") != tcfg.task:
        raise ValueError(f"dataset {dataset} holds task {manifest.get('task')!r}, not task = {tcfg.task!r}")
    need, have = architectures.demo_controller(tcfg.arch), manifest.get("controller", "wave_impedance")
    if need is not None and need != have:
        raise ValueError(f"dataset {dataset} was collected with the slave controller {have!r}; arch = "
                         f"{tcfg.arch!r} acts through {need!r}, so its waves would not mean the same. Collect "
                         f"with `wavejax collect {tcfg.task} --arch {tcfg.arch}`")
    task = task_for(tcfg, backend)
    pcfg = dataclasses.replace(pcfg, arch=tcfg.arch,
                               obs_keys=policy.obs_keys_for(task, tcfg.arch, tcfg.data.observe_force,
                                                            tcfg.data.observe_gripper),
                               action_dim=7 if task.has_gripper else 6)
    train_ids, val_ids = data.split_demos(len(arrays["length"]), tcfg.split, tcfg.data.val_fraction)
    seq_train = data.sequences(arrays, pcfg.obs_keys, tcfg.arch, task.has_gripper, train_ids)
    seq_val = data.sequences(arrays, pcfg.obs_keys, tcfg.arch, task.has_gripper, val_ids) if len(val_ids) else None
    i = np.asarray(seq_train.index)
    base = policy.action_base(pcfg, {k: arrays[f"obs/{k}"].shape[-1] for k in pcfg.obs_keys})
    norm = policy.fit_norm(np.asarray(seq_train.obs)[i[:, 0], i[:, 1]], np.asarray(seq_train.act)[i[:, 0], i[:, 1]],
                           base)
    return tcfg, task, pcfg, seq_train, seq_val, norm, manifest


def epochs(epoch_fn: Callable, val_fn: Callable | None, params, opt, key: Callable, first: int, last: int):
    """Epochs ``first`` to ``last - 1`` of ``epoch_fn`` (:func:`make_epoch_fn`, or a scan's vmapped over
    members) from keys ``key(epoch)``, yielding ``(params, opt_state, row)``: its mean ``loss`` and
    ``grad_norm``, last ``lr``, ``val_loss`` and ``seconds``, as lists over a scan's members."""
    for epoch in range(first, last):
        t0 = time.perf_counter()
        params, opt, m = epoch_fn(params, opt, key(epoch))
        row = {"epoch": epoch + 1, **{k: np.asarray(m[n]).tolist()
                                      for k, n in (("loss", "loss"), ("lr", "lr_last"), ("grad_norm", "grad_norm"))}}
        if val_fn is not None:
            row["val_loss"] = np.asarray(val_fn(params)).tolist()
        row["seconds"] = round(time.perf_counter() - t0, 3)
        yield params, opt, row


def metadata(epoch: int, history: list, steps: int, **extra) -> dict:
    """A checkpoint's metadata after ``epoch`` epochs of ``steps`` steps: its history, when and where."""
    return {"epoch": epoch, "history": history, "steps_per_epoch": steps, "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "device": str(jax.devices()[0]), **extra}


def _rollout_score(row: dict) -> tuple:
    """How a checkpoint's rollout check ranks: success, then mean reward (NaN ranks lowest; a row without a
    reward ranks by success alone)."""
    reward = row.get("rollout_reward", np.nan)
    return (row["rollout_success"], -np.inf if np.isnan(reward) else reward)


def train(tcfg: TrainConfig, pcfg: PolicyConfig, *, resume: bool = True,
          progress: Callable[[dict], None] | None = None, backend: str = "auto") -> dict:
    """Train, checkpointing every ``eval_every`` epochs into ``tcfg.out``; returns a summary.

    ``last.ckpt`` is the latest checkpoint, ``best.ckpt`` the one whose rollouts (``eval_envs`` > 0) did best
    (:func:`_rollout_score`), ``epoch_<epoch, 5 digits>.ckpt`` each of them. With ``resume`` and a
    ``last.ckpt`` of the same config in ``out``, training continues from it (``epochs``, ``max_seconds`` and
    ``devices`` may differ). The in-training rollouts run on ``backend``, which the metadata records.
    """
    tcfg, task, pcfg, seq_train, seq_val, norm, manifest = prepare(tcfg, pcfg, backend)
    stored, sched, ev = config.run_config(tcfg, pcfg), tcfg.schedule, tcfg.evaluation
    out = Path(tcfg.out)
    last = out / "last.ckpt"
    plan = epoch_plan(tcfg, pcfg, seq_train)
    steps = plan.steps
    root = jax.random.key(tcfg.seed)
    obs_dim = int(seq_train.obs.shape[-1])

    history, start = [], 0
    if resume and last.is_file():
        # A resumed run may be given more epochs, or other devices; anything else that differs is an error.
        ckpt = checkpoint.load(last, expect_config=stored,
                               ignore=("train.schedule.epochs", "train.schedule.max_seconds", "train.schedule.devices"))
        params = jax.tree.map(jnp.asarray, ckpt["params"])
        opt = optim.AdamState(**jax.tree.map(jnp.asarray, ckpt["opt_state"]))  # as opt._asdict() stored it
        start, history = int(ckpt["metadata"]["epoch"]), list(ckpt["metadata"]["history"])
    else:
        params = policy.init(pcfg, jax.random.fold_in(root, 1 << 30), obs_dim, norm)
        opt = optim.init(params)

    epoch_fn = make_epoch_fn(pcfg, tcfg, seq_train, plan)
    devices, mesh = data_devices(tcfg), data_mesh(tcfg)
    params, opt = parallel.replicate((params, opt), mesh)
    val_fn = make_val_fn(pcfg, seq_val, min(sched.batch, 256)) if seq_val is not None else None
    eval_fn = (evaluate.make_eval_fn(task, task.default_params(), pcfg,
                                     rollout.default_chunk(task.backend, ev.eval_envs))
               if ev.eval_envs else None)
    threshold = tasks.entry(tcfg.task).success_threshold if ev.success_threshold is None else ev.success_threshold
    stopped = out_of_time = False
    # best.ckpt: the earliest checkpoint of the highest _rollout_score so far
    best = max((_rollout_score(r) for r in history if "rollout_success" in r), default=(-1.0, -np.inf))
    t_start = time.perf_counter()
    for params, opt, row in epochs(epoch_fn, val_fn, params, opt, lambda e: jax.random.fold_in(root, e), start,
                                   sched.epochs):
        epoch = row["epoch"] - 1
        out_of_time = bool(sched.max_seconds) and time.perf_counter() - t_start > sched.max_seconds
        checkpointing = (epoch + 1) % ev.eval_every == 0 or epoch + 1 == sched.epochs or out_of_time
        if checkpointing and eval_fn is not None:
            keys = jax.random.split(jax.random.fold_in(jax.random.key(tcfg.seed + 7919), epoch), ev.eval_envs)
            success, nan, _, reward = (np.asarray(x) for x in eval_fn(keys, parallel.unreplicate(params, mesh)))
            s = evaluate.summarize(success, nan, 1, ev.eval_envs, reward)
            row |= {"rollout_success": s["mean"], "rollout_nan": s["nan_episodes"], "rollout_reward": s["mean_reward"]}
            stopped = row["rollout_success"] >= threshold
        history.append(row)
        if checkpointing:
            meta = metadata(epoch + 1, history, steps, data_devices=devices, backend=task.backend)
            paths = [last, out / f"epoch_{epoch + 1:05d}.ckpt"]
            if "rollout_success" in row and _rollout_score(row) > best:
                best = _rollout_score(row)
                paths.append(out / "best.ckpt")
            for path in paths:
                checkpoint.save(path, config=stored, params=params, opt_state=opt._asdict(),
                                dataset=manifest["sha256"], metadata=meta)
        if progress:
            progress(row)
        if stopped or out_of_time:
            break
    return {"epochs": history[-1]["epoch"] if history else start, "history": history,
            "checkpoint": str(last),
            "best_checkpoint": str(out / "best.ckpt" if (out / "best.ckpt").is_file() else last),
            "policy_config": pcfg, "params": parallel.unreplicate(params, mesh), "task": task,
            "steps_per_epoch": steps, "data_devices": devices, "stopped_early": stopped,
            "stopped_on_time": out_of_time}
