"""Training configuration by concern: one home for each field, overrides by path or name, device counts."""

import jax
import pytest

from wavejax import config, train
from wavejax.train import TrainConfig
from conftest import SMALL


def test_data_parallel_device_count():
    n, cfg = jax.local_device_count(), lambda **kw: config.replace(TrainConfig(), **kw)
    assert train.data_devices(cfg(batch=4 * n)) == n  # 0: all local devices that divide the batch
    assert train.data_devices(cfg(batch=1)) == 1
    assert train.data_devices(cfg(batch=4 * n, devices=1)) == 1 and train.data_mesh(cfg(devices=1)) is None
    with pytest.raises(ValueError, match=r"TrainConfig.schedule.batch = 301 is not divisible by devices = 2"):
        cfg(batch=301, devices=2)
    with pytest.raises(ValueError, match=f"TrainConfig.schedule.devices = {n + 1}, but there are {n} local devices"):
        train.data_devices(cfg(batch=n + 1, devices=n + 1))


def test_every_field_has_one_home_and_is_named_by_path_or_name():
    """The train config's leaf names are unique, so ``--set`` and ``config.replace`` take a field by its
    dotted path or its name alone; the parts' checks see all of their changes at once; an unknown name is
    one line listing the fields; the traced scan view is read from the configs."""
    base = TrainConfig()
    names = [p.rsplit(".", 1)[-1] for p in config.leaves(base)]
    assert len(names) == len(set(names)) and "optim.weight_decay" in config.leaves(base)
    a = config.override(base, ["weight_decay=0.02", "schedule.lr_max=1e-2", "lr_min=1e-3", "split_seed=None"],
                        "--set")
    assert a == config.replace(base, **{"optim.weight_decay": 0.02}, lr_max=1e-2, lr_min=1e-3)
    assert (a.optim.weight_decay, a.schedule.lr_max, a.data.split_seed) == (0.02, 1e-2, None)
    assert train.hyper(a, SMALL) == train.Hyper(1e-2, 1e-3, 0.02, 0.0)
    with pytest.raises(ValueError, match=r"^--set colour: unknown field of TrainConfig; fields .*'optim.weight_decay'"):
        config.override(base, ["colour=red"], "--set")
    with pytest.raises(ValueError, match=r"--set optim.epochs: unknown field"):
        config.override(base, ["optim.epochs=3"], "--set")
    with pytest.raises(ValueError, match=r"TrainConfig.schedule.lr_min = 0.001, lr_max = 0.0001; need 0 < min"):
        config.replace(base, lr_min=1e-3)
    with pytest.raises(ValueError, match=r"^TrainConfig.data.val_fraction = 1.5; allowed \[0, 1\)$"):
        config.override(base, ["val_fraction=1.5"], "--set")
