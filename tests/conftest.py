"""Test-session settings: MJX compiles slowly on CPU, so reuse compiled programs across runs on this machine; give
XLA's CPU pool the one thread the entry points give it (``cli.avoid_cpu_cholesky_deadlock``), before any test
starts JAX's backend, so that the tests run MJX as users do and cannot hang in jaxlib 0.10's batched Cholesky; and
drop compiled programs before the process runs out of memory mappings."""

import gc

import jax
import pytest

from mjx_irl.cli import avoid_cpu_cholesky_deadlock, enable_compilation_cache

enable_compilation_cache()
avoid_cpu_cholesky_deadlock(log=None)


def memory_mappings() -> tuple[int, int] | None:
    """(mappings this process holds, the kernel's limit per process), or None where /proc does not tell."""
    try:
        with open("/proc/self/maps", "rb") as maps:
            count = sum(1 for _ in maps)
        with open("/proc/sys/vm/max_map_count") as limit:
            return count, int(limit.read())
    except (OSError, ValueError):
        return None


def free_compiled_programs() -> None:
    jax.clear_caches()
    gc.collect()


# Each compiled XLA:CPU program keeps its machine code in memory mappings of its own (about 3 for a one-line
# function, thousands for an MJX step), and the kernel allows a process 65530 of them (vm.max_map_count). Kept for
# the whole session, the suite's programs ran out of them: the full suite died in test_train_irl (SIGABRT in CI,
# SIGSEGV here, 2026-12-17) while every module passed when run alone; with the persistent cache off the process
# held 56K mappings from test_resume on, and test_env_fidelity alone reaches 35K. Programs compiled again after a
# clear mostly load from the persistent compilation cache.
@pytest.fixture(autouse=True, scope="module")
def free_compiled_programs_after_each_module():
    yield
    free_compiled_programs()


@pytest.fixture(autouse=True)
def free_compiled_programs_past_half_the_mapping_limit():
    yield
    mappings = memory_mappings()
    if mappings is not None and mappings[0] > mappings[1] // 2:
        free_compiled_programs()
