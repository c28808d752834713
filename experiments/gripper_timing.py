"""When does a trained Lift policy switch its gripper, against the operator, on held-out demos?

    python experiments/gripper_timing.py RUN/last.ckpt

Teacher-forced: every window (or, for the stream attention, the whole episode) comes from the
demonstration itself, so this reads what the network learned, not what it does in closed loop. For each validation demo it prints the step(s) where the label's close
command switches sign and where the prediction's does, and the motion channel's mean relative error.
A prediction that switches exactly one step after every label is reading the fingers, not the scene
(the reason the policy does not observe the finger positions by default).
"""

import sys

from wavejax import data, policy  # first: importing wavejax sets XLA's flags (wavejax.env), before jax
from wavejax.config import load_policy
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def main(path: str) -> None:
    tcfg, pcfg, params = load_policy(path)
    arrays, _ = data.load(tcfg.data.dataset)
    _, val = data.split_demos(len(arrays["length"]), tcfg.split, tcfg.data.val_fraction)
    seq = data.sequences(arrays, pcfg.obs_keys, tcfg.arch, True, val)

    def predict(demo, t):
        obs, _, mask = data.window(seq, demo, t, pcfg.context)
        return policy.act(pcfg, params, obs, mask)

    def predict_episode(demo):  # the stream attention: its sequence forward over the whole demo
        obs, _, mask = data.episode(seq, demo)
        return policy.denormalize(params, policy.apply(pcfg, params, obs, mask), obs)

    T, demos = seq.obs.shape[1], jnp.arange(len(val))
    if pcfg.attention == "stream":
        pred = np.asarray(jax.jit(jax.vmap(predict_episode))(demos))
    else:
        pred = np.asarray(jax.jit(jax.vmap(jax.vmap(predict, (None, 0)), (0, None)))(demos, jnp.arange(T)))
    act, length = np.asarray(seq.act), np.asarray(seq.length)
    for i, d in enumerate(val):
        L = length[i]
        switch = lambda g: (np.flatnonzero(np.diff(np.sign(g)) != 0) + 1).tolist()
        err = np.abs(pred[i, :L, :6] - act[i, :L, :6]).mean() / np.abs(act[i, :L, :6]).mean()
        print(f"demo {d}: label switches at {switch(act[i, :L, 6])}, prediction at {switch(pred[i, :L, 6])[:8]}, "
              f"motion relative error {err:.3f}")


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        sys.exit(0 if len(sys.argv) == 2 else 2)
    main(sys.argv[1])
