"""The transformer policy: causality, gradients, masking, and jit/vmap equivalence."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from wavejax import policy
from wavejax.policy import PolicyConfig

CFG = PolicyConfig(arch="WA", obs_keys=("a",), action_dim=7, layers=2, heads=2, embed=16, hidden=32,
                   context=8, dropout=0.1)
OBS = 5


@pytest.fixture(scope="module")
def params():
    return policy.init(CFG, jax.random.key(0), OBS)


def test_causal_by_gradient(params):
    obs = jax.random.normal(jax.random.key(1), (CFG.context, OBS))
    mask = jnp.ones(CFG.context, bool)
    jac = jax.jacrev(lambda o: policy.apply(CFG, params, o, mask))(obs)  # (T, A, T, O)
    influence = jnp.abs(jac).sum(axis=(1, 3))                              # (T out, T in)
    later = jnp.triu(jnp.ones_like(influence), k=1).astype(bool)
    assert float(influence[later].max()) == 0.0
    assert float(influence[~later].min()) > 0.0


def test_masked_positions_do_not_matter(params):
    obs = jax.random.normal(jax.random.key(2), (CFG.context, OBS))
    mask = jnp.arange(CFG.context) >= 3
    a = policy.apply(CFG, params, obs, mask)
    b = policy.apply(CFG, params, obs.at[:3].set(100.0), mask)
    np.testing.assert_allclose(a[3:], b[3:], atol=1e-5)


def test_check_grads(params):
    obs = jax.random.normal(jax.random.key(3), (4, OBS))
    mask = jnp.ones(4, bool)
    check_grads(lambda o: policy.apply(CFG, params, o, mask), (obs,), order=1, modes=["rev"],
                atol=5e-2, rtol=5e-2, eps=1e-2)
    check_grads(lambda w: policy.apply(CFG, dict(params, pos=w), obs, mask), (params["pos"],), order=1,
                modes=["rev"], atol=5e-2, rtol=5e-2, eps=1e-2)


def test_jit_and_vmap_agree_with_unbatched(params):
    obs = jax.random.normal(jax.random.key(4), (3, CFG.context, OBS))
    mask = jnp.ones((3, CFG.context), bool)
    f = lambda o, m: policy.apply(CFG, params, o, m)
    ref = np.stack([np.asarray(f(obs[i], mask[i])) for i in range(3)])
    np.testing.assert_allclose(jax.jit(jax.vmap(f))(obs, mask), ref, atol=1e-5)
    np.testing.assert_allclose(jax.jit(f)(obs[0], mask[0]), ref[0], atol=1e-5)


def test_dropout_only_when_training(params):
    obs = jax.random.normal(jax.random.key(5), (CFG.context, OBS))
    mask = jnp.ones(CFG.context, bool)
    a = policy.apply(CFG, params, obs, mask, jax.random.key(0), train=True)
    b = policy.apply(CFG, params, obs, mask, jax.random.key(1), train=True)
    c = policy.apply(CFG, params, obs, mask, jax.random.key(0), train=False)
    d = policy.apply(CFG, params, obs, mask, jax.random.key(1), train=False)
    assert float(jnp.abs(a - b).max()) > 1e-4
    np.testing.assert_array_equal(c, d)


@pytest.mark.parametrize("layers,dtype", [(1, "float32"), (3, "float32"), (2, "bfloat16")])
def test_acting_computes_the_full_forwards_last_position(layers, dtype):
    """``act`` runs the last block at the last position alone (``last_only``): its action is the full
    forward's at that position, for windows with padding in front, at any depth and in bfloat16."""
    cfg = dataclasses.replace(CFG, layers=layers, compute_dtype=dtype)
    atol = 1e-5 if dtype == "float32" else 1e-4
    p = policy.init(cfg, jax.random.key(6), OBS)
    obs = jax.random.normal(jax.random.key(7), (4, cfg.context, OBS))
    mask = jnp.arange(cfg.context)[None, :] >= jnp.array([0, 1, 5, 7])[:, None]  # the last: one real step
    full = jax.vmap(lambda o, m: policy.apply(cfg, p, o, m)[-1])(obs, mask)
    last = jax.vmap(lambda o, m: policy.apply(cfg, p, o, m, last_only=True))(obs, mask)
    assert last.shape == (4, 1, cfg.action_dim)
    np.testing.assert_allclose(last[:, 0], full, atol=atol)
    acted = jax.vmap(lambda o, m: policy.act(cfg, p, o, m))(obs, mask)
    np.testing.assert_allclose(acted, jax.vmap(lambda a, o: policy.denormalize(p, a, o[-1]))(full, obs),
                               atol=atol)
    with pytest.raises(ValueError, match="last_only = True is for inference"):
        policy.apply(cfg, p, obs[0], mask[0], jax.random.key(0), train=True, last_only=True)


def test_params_are_stacked_per_layer(params):
    assert params["transformer"]["wq"].shape == (CFG.layers, CFG.embed, CFG.heads, CFG.embed // CFG.heads)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="context = 61"):
        PolicyConfig(context=61)
    with pytest.raises(ValueError, match="architecture = 'XX'"):
        PolicyConfig(arch="XX")
    with pytest.raises(ValueError, match="embed = 30 must be a multiple of heads = 8"):
        PolicyConfig(embed=30, heads=8)
    with pytest.raises(ValueError, match="compute_dtype = 'float16' is unknown"):
        PolicyConfig(compute_dtype="float16")
    with pytest.raises(ValueError, match=r"attention = 'cached'; allowed: \('window', 'stream'\)"):
        PolicyConfig(attention="cached")
    with pytest.raises(ValueError, match="attention = 'window'; it needs 'stream'"):
        policy.stream_memory(CFG)


def test_the_benchmarks_offer_every_attention():
    """benchmarks/run.py spells the attentions out, for argparse before jax is imported."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "run.py"
    spec = importlib.util.spec_from_file_location("benchmarks_run", path)
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)
    assert run.ATTENTIONS == policy.ATTENTIONS


def test_bfloat16_matmuls_track_float32_and_keep_float32_outputs_and_grads(params):
    cfg16 = PolicyConfig(**{**CFG.__dict__, "compute_dtype": "bfloat16"})
    obs = jax.random.normal(jax.random.key(4), (CFG.context, OBS))
    mask = jnp.arange(CFG.context) >= 2
    a = policy.apply(CFG, params, obs, mask)
    b = policy.apply(cfg16, params, obs, mask)
    assert b.dtype == jnp.float32
    assert 0.0 < float(jnp.abs(a - b).max()) < 0.05 * float(jnp.abs(a).max())  # bf16 has 8 mantissa bits
    g = jax.grad(lambda p: jnp.sum(policy.apply(cfg16, p, obs, mask) ** 2))(params)
    assert all(x.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    # the products that only feed another matmul stay bfloat16, as under autocast
    jaxpr = jax.make_jaxpr(lambda p: policy.apply(cfg16, p, obs, mask))(params).jaxpr
    dots = [str(d) for d in _dot_output_dtypes(jaxpr)]
    # in the layers' scan body (traced once) q, k, v, the attention's output and the hidden layer in bfloat16,
    # the logits and the two products that join the residual stream in float32; the encoder's and head's 2
    # layers each in float32
    assert {d: dots.count(d) for d in set(dots)} == {"bfloat16": 5, "float32": 3 + 4}


def _dot_output_dtypes(jaxpr):
    """The output dtype of every dot_general in ``jaxpr``, nested jaxprs (scan, pjit, custom_vjp) included."""
    out = []
    for e in jaxpr.eqns:
        if e.primitive.name == "dot_general":
            out.append(e.outvars[0].aval.dtype)
        for v in e.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else [v]):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    out += _dot_output_dtypes(inner)
    return out


def test_residual_policy_predicts_the_change_from_the_previous_action():
    cfg = PolicyConfig(arch="MA", obs_keys=("ee_pos", "prev_xd_r", "cube_pos"), action_dim=7, residual=True)
    base = policy.action_base(cfg, {"ee_pos": 3, "prev_xd_r": 6, "cube_pos": 3})
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(400, 12)).astype(np.float32)
    act = rng.normal(size=(400, 7)).astype(np.float32)
    act[:, :6] = obs[:, 3:9] + 0.01 * act[:, :6]  # labels that mostly repeat the previous action
    np.testing.assert_array_equal(obs @ base, np.concatenate([obs[:, 3:9], np.zeros((400, 1))], 1))
    params = {"norm": policy.fit_norm(obs, act, base)}
    target = np.asarray(policy.normalize_actions(params, act, obs))
    np.testing.assert_allclose(target.std(0), 1.0, rtol=1e-3)   # the change, at unit scale
    np.testing.assert_allclose(policy.denormalize(params, target, obs), act, atol=1e-5)
    outright = policy.action_base(PolicyConfig(**{**cfg.__dict__, "residual": False}),
                                  {"ee_pos": 3, "prev_xd_r": 6, "cube_pos": 3})
    assert not outright.any()
    with pytest.raises(ValueError, match="previous action 'prev_xd_r'"):
        policy.action_base(PolicyConfig(arch="MA", obs_keys=("ee_pos",)), {"ee_pos": 3})


STREAM = dataclasses.replace(CFG, attention="stream", context=3, layers=2, dropout=0.0)


def _stream_params(cfg, seed=8):
    """Params of ``cfg`` with a random offset bias (it is zero at init, which would hide a misplaced one)."""
    p = policy.init(cfg, jax.random.key(seed), OBS)
    bias = p["transformer"]["rel_bias"]
    p["transformer"]["rel_bias"] = jax.random.normal(jax.random.key(seed + 1), bias.shape)
    return p


def test_stream_attention_sees_a_band_and_not_where_the_sequence_starts():
    """Banded by ``context`` with no absolute positions: output t depends on inputs t - L (W - 1) .. t alone
    (L layers, band W), and is the same whatever the sequence's first step, once that band is inside it."""
    p, T = _stream_params(STREAM), 12
    assert "pos" not in p and p["transformer"]["rel_bias"].shape == (STREAM.layers, STREAM.heads, STREAM.context)
    obs = jax.random.normal(jax.random.key(9), (T, OBS))
    mask = jnp.ones(T, bool)
    apply = jax.jit(lambda p, o, m: policy.apply(STREAM, p, o, m))
    jac = jax.jit(jax.jacrev(lambda o: apply(p, o, mask)))(obs)              # (T, A, T, O)
    influence = np.asarray(jnp.abs(jac).sum(axis=(1, 3)))                    # (T out, T in)
    back = np.arange(T)[:, None] - np.arange(T)[None, :]
    reach = STREAM.layers * (STREAM.context - 1)
    inside = (back >= 0) & (back <= reach)
    assert influence[~inside].max() == 0.0 and influence[inside].min() > 0.0
    np.testing.assert_allclose(apply(p, obs[3:], mask[3:])[reach:], apply(p, obs, mask)[3 + reach:], atol=1e-5)
    g = jax.jit(jax.grad(lambda q: jnp.sum(apply(q, obs, mask) ** 2)))(p)
    assert float(jnp.abs(g["transformer"]["rel_bias"]).min()) > 0.0          # every offset's bias learns


@pytest.mark.parametrize("layers,dtype,T", [(3, "float32", 11), (2, "bfloat16", 5)])
def test_a_streamed_policy_acts_as_its_sequence_forward_over_the_episode(layers, dtype, T):
    """``policy.memory`` of the stream attention runs one step at a time on its keys-and-values cache:
    jitted and vmapped over episodes, every step's action is the one the sequence forward (what training
    sees) gives at that step of the episode so far, past the point where the ring has wrapped several times.
    The sequence forward attends block by block at T = 11 (over twice the band) and densely at T = 5."""
    cfg = dataclasses.replace(STREAM, layers=layers, compute_dtype=dtype)
    p, B = _stream_params(cfg), 3
    obs = jax.random.normal(jax.random.key(10), (B, T, OBS))
    mem = policy.memory(cfg)

    @jax.jit
    def streamed(obs):
        def one(o):
            return jax.lax.scan(lambda s, x: mem.step(p, s, x)[::-1], mem.init(OBS), o)[1]
        return jax.vmap(one)(obs)

    seq = jax.vmap(lambda o: policy.denormalize(p, policy.apply(cfg, p, o, jnp.ones(T, bool)), o))(obs)
    np.testing.assert_allclose(streamed(obs), seq, atol=1e-5 if dtype == "float32" else 2e-2)
    # the window memory, for comparison, is the paper's act on the last ``context`` steps
    wcfg = dataclasses.replace(cfg, attention="window")
    wp, wmem = policy.init(wcfg, jax.random.key(8), OBS), policy.memory(wcfg)
    state = wmem.init(OBS)
    for t in range(4):
        a, state = wmem.step(wp, state, obs[0, t])
    np.testing.assert_allclose(a, policy.act(wcfg, wp, obs[0, 1:4], jnp.ones(3, bool)), atol=1e-6)
