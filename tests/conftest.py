"""Test-session settings: MJX compiles slowly on CPU, so reuse compiled programs across runs on this machine; and
give XLA's CPU pool the one thread the entry points give it (``cli.avoid_cpu_cholesky_deadlock``), before any test
starts JAX's backend, so that the tests run MJX as users do and cannot hang in jaxlib 0.10's batched Cholesky."""

from mjx_irl.cli import avoid_cpu_cholesky_deadlock, enable_compilation_cache

enable_compilation_cache()
avoid_cpu_cholesky_deadlock(log=None)
