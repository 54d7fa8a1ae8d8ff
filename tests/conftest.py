"""Test-session settings: MJX compiles slowly on CPU, so reuse compiled programs across runs on this machine."""

import os

import jax

jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "MJX_IRL_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mjx_irl", "jax")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
