"""The process's setup before jax is imported (wavejax.env): what ``import wavejax`` does to XLA_FLAGS and
the host devices in a fresh process, quietly; the warning when jax came first; the device-count and cache
variables read, and their bad values named."""

import importlib.util
import json
import os
import subprocess
import sys
import warnings

import jax
import pytest

from wavejax import env
from conftest import ROOT

CUDA = any(importlib.util.find_spec(f"jax_cuda{v}_plugin") for v in (12, 13))


def test_a_fresh_import_sets_the_cpu_flags_and_devices_quietly():
    """In a process of its own, ``import wavejax`` adds the fusion flag and ``$WAVEJAX_CPU_DEVICES`` host
    devices to XLA_FLAGS before jax starts, so jax then has that many devices; MJX's "Failed to import
    warp" lines are not printed."""
    code = ("import os, json, wavejax, jax; "
            "print(json.dumps([os.environ.get('XLA_FLAGS'), jax.local_device_count(), jax.default_backend()]))")
    run_env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | {env.CPU_DEVICES_ENV: "3"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env=run_env)
    assert run.returncode == 0 and "warp" not in run.stdout + run.stderr, run.stdout + run.stderr
    flags, devices, backend = json.loads(run.stdout.strip().splitlines()[-1])
    if CUDA:  # the flags are skipped where a CUDA plugin is installed
        assert flags is None
        return
    assert flags == f"{env.CPU_XLA_FLAGS} --xla_force_host_platform_device_count=3"
    assert backend == "cpu" and devices == 3


def test_set_xla_flags_warns_when_jax_came_first(monkeypatch):
    """Called after jax is imported, the CPU flag can no longer take effect: say so, do not stay silent."""
    if CUDA:
        pytest.skip("with a CUDA plugin the CPU flags are not set at all")
    monkeypatch.setenv("XLA_FLAGS", "")
    with pytest.warns(RuntimeWarning, match="imported before"):
        env.set_xla_flags()
    monkeypatch.setenv("XLA_FLAGS", env.CPU_XLA_FLAGS)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.set_xla_flags()  # the flag is there (as the test session set it): nothing to say
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]


def test_the_device_count_and_cache_variables_are_read_and_bad_values_named(monkeypatch):
    monkeypatch.delenv(env.CPU_DEVICES_ENV, raising=False)
    assert env.cpu_devices() == (os.cpu_count() or 1)  # one per core
    monkeypatch.setenv(env.CPU_DEVICES_ENV, "3")
    assert env.cpu_devices() == 3
    for text, message in (("two", "WAVEJAX_CPU_DEVICES = 'two' is not an integer"),
                          ("0", "WAVEJAX_CPU_DEVICES = 0; must be >= 1")):
        monkeypatch.setenv(env.CPU_DEVICES_ENV, text)
        with pytest.raises(ValueError, match=message):
            env.cpu_devices()
    # the cache turned off leaves the session's cache folder alone
    folder = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv(env.CACHE_ENV, "0")
    assert env.enable_cache() is None and env.enable_cache(path=False) is None
    assert jax.config.jax_compilation_cache_dir == folder
