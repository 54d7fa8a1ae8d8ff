"""Command-line plumbing: error types, exit codes, one-line error reporting and argument parsers.

Exit statuses of ``python -m mjx_irl.run``:

* ``0``: success.
* ``2`` (``EXIT_USAGE``): the user asked for something impossible (bad flag, bad value, a run directory
  that is in the way, a missing or malformed demo file); nothing was trained.
* ``3`` (``EXIT_DIVERGED``): training produced a NaN/Inf; the message names the iteration and quantity.
* ``130`` (``EXIT_INTERRUPTED``): Ctrl-C (or SIGTERM where a ``DeferredInterrupt`` catches it), the shell's
  convention (128 + SIGINT).

Each of these prints exactly one line ``error: <message>`` on stderr and no traceback; anything else
(a bug) still raises with its full traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import itertools
import math
import re
import signal
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, NoReturn, TypeVar

import numpy as np

EXIT_USAGE = 2  # argparse's own convention for usage errors
EXIT_DIVERGED = 3
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention

_MAX_SEED = 2**32 - 1  # without jax_enable_x64, jax.random.key(2**32) silently equals key(0)
_MAX_SEED_COUNT = 65536  # guards against a typo such as 0-40000000 allocating millions of runs


def enable_compilation_cache() -> str:
    """Turn on JAX's persistent compilation cache and return its folder.

    An MJX training step takes minutes to compile (measured: 1-4 min on 2 CPU cores; the env step alone 51-72 s
    on an H100); with the cache, a
    second run of the same configuration on the same machine and JAX version loads the compiled program instead.
    The folder is ``$JAX_COMPILATION_CACHE_DIR`` if set, else ``$MJX_IRL_JAX_CACHE``, else
    ``~/.cache/mjx_irl/jax``; programs that compiled in under 2 s are not stored.
    """
    import os

    import jax

    folder = jax.config.jax_compilation_cache_dir or os.environ.get(
        "MJX_IRL_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "mjx_irl", "jax"))
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
    return folder


# jaxlib 0.10 on a CPU splits batched LAPACK factorizations over XLA's CPU thread pool and waits for the parts on
# that same pool: when every pool thread is such a waiter the run hangs at 0 % CPU (experiments/RESULTS.md,
# "batched Cholesky deadlock"). No batch size is safe in real MJX programs: a relocate DAPG run of 24 envs and a
# 25-episode pen rollout hung (2026-12-17), far below the onset a bare Cholesky batch shows (B n^2 > 2^16). A
# one-thread pool cannot deadlock, and on 2 cores it is no slower (cpu-smoke hammer: 9.7 s per iteration against
# 11.4 s with two threads, 2026-12-17). jaxlib 0.11 runs the parts inline in open-source builds (jax-ml/jax PR
# #39383): the reproduction that hangs here on 0.10.2 finished on jaxlib 0.11.2's CPU backend, two cores, no
# PJRT_NPROC (H200 host, 2026-12-17; experiments/RESULTS.md).
CPU_DEADLOCK_FIXED_JAXLIB = (0, 11)


def gpu_plugin_installed() -> bool:
    """Whether a JAX CUDA or ROCm plugin is importable, found without starting any JAX backend."""
    import importlib.util

    return any(importlib.util.find_spec(name) is not None
               for name in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin"))


def avoid_cpu_cholesky_deadlock(environ: dict[str, str] | None = None, gpu_plugin: bool | None = None,
                                jaxlib_version: str | None = None,
                                log: Callable[[str], None] | None = functools.partial(print, flush=True),
                                ) -> str | None:
    """Before JAX starts its CPU backend: give XLA's CPU pool one thread (``PJRT_NPROC=1``), which cannot deadlock,
    when the run will be on the CPU (``JAX_PLATFORMS=cpu``, or no GPU plugin installed), the installed jaxlib is
    older than ``CPU_DEADLOCK_FIXED_JAXLIB`` and the user has not set ``PJRT_NPROC``.

    Returns the line it passes to ``log`` (default: print it) when it set the variable, else None. ``environ``,
    ``gpu_plugin`` and ``jaxlib_version`` default to ``os.environ``, ``gpu_plugin_installed()`` and the installed
    jaxlib's version. Called after the backend has started it changes nothing in this process (only in its
    children).
    """
    import importlib.metadata
    import os

    environ = os.environ if environ is None else environ
    platforms = environ.get("JAX_PLATFORMS", "")
    on_cpu = platforms.strip().lower() == "cpu" or (
        not platforms and not (gpu_plugin_installed() if gpu_plugin is None else gpu_plugin))
    version = importlib.metadata.version("jaxlib") if jaxlib_version is None else jaxlib_version
    release = tuple(int(part) for part in re.findall(r"\d+", version)[:2])
    if not on_cpu or release >= CPU_DEADLOCK_FIXED_JAXLIB or "PJRT_NPROC" in environ:
        return None
    environ["PJRT_NPROC"] = "1"
    note = (f"CPU run: XLA's CPU pool gets one thread (PJRT_NPROC=1), as jaxlib {version} can deadlock a larger "
            "pool on batched Cholesky factorizations (README, known problem)")
    if log is not None:
        log(note)
    return note


# XLA's GPU programs are not deterministic unless asked to be (atomic adds; autotuning may pick other kernels), so two
# GPU runs of one command drift apart from their first iteration; under this flag the same 3 hammer iterations came
# out byte for byte twice, and without it 25 of the 34 metrics differed at iteration 0 (one H100, 2026-12-25;
# experiments/RESULTS.md, "Hammer's Table I on MJX to 100 iterations"). The CPU backend repeats without it.
DETERMINISTIC_GPU_FLAG = "--xla_gpu_deterministic_ops"


def request_deterministic_gpu_ops(environ: dict[str, str] | None = None) -> str | None:
    """Before JAX starts its backend: add ``--xla_gpu_deterministic_ops=true`` to ``XLA_FLAGS``.

    XLA reads ``XLA_FLAGS`` once, when the backend starts; called later it changes nothing in this process (only
    in its children). Returns the ``XLA_FLAGS`` it wrote into ``environ`` (default ``os.environ``), or None when
    they already turn the flag on. Where the flag appears more than once the last one counts (XLA parses them in
    order); XLA takes a bare flag, true or 1 (any case, quoted or not) as on and false or 0 as off.

    Raises:
      UsageError: ``XLA_FLAGS`` turn the flag off, or give it a value XLA would refuse.
    """
    import os

    environ = os.environ if environ is None else environ
    flags = environ.get("XLA_FLAGS", "")
    given = re.findall(r"(?:^|\s)" + re.escape(DETERMINISTIC_GPU_FLAG) + r"(=\S*)?(?=\s|$)", flags)
    if given:
        value = given[-1].removeprefix("=").strip("\"'").lower() if given[-1] else "true"
        if value in ("true", "1"):
            return None
        state = "turn it off" if value in ("false", "0") else "give it a value XLA refuses"
        raise UsageError(f"deterministic GPU ops asked for, but XLA_FLAGS {state}: {flags!r}")
    environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_GPU_FLAG}=true".strip()
    return environ["XLA_FLAGS"]


class UsageError(argparse.ArgumentTypeError):
    """The user asked for something that cannot be done; reported as one line, exit status 2.

    It subclasses ``argparse.ArgumentTypeError`` so that the parsers below can be passed straight to
    ``add_argument(type=...)``: argparse then reports ``argument --seeds: <our message>`` instead of its
    generic ``invalid parse_seeds value``. Outside argparse it is an ordinary exception.
    """


class TrainingDiverged(Exception):
    """A non-finite value appeared in physics or losses; reported as one line, exit status 3.

    Attributes:
      iteration: the training iteration (0-based) whose metrics held the value.
      quantity: name of the offending metric (with an index for non-scalar metrics).
      value: the offending value, as a Python float.
    """

    def __init__(self, iteration: int, quantity: str, value: float):
        self.iteration = int(iteration)
        self.quantity = str(quantity)
        self.value = float(value)
        super().__init__(f"training diverged at iteration {self.iteration}: {self.quantity} is {self.value}")


# Exception types that main_guard reports as usage errors (exit 2). Callers extend it, e.g.
# ``main_guard(main, usage_errors=USAGE_ERRORS + (DemoError,))``; a tuple, so nothing can mutate it.
USAGE_ERRORS: tuple[type[BaseException], ...] = (UsageError,)


def one_line(message: object) -> str:
    """``str(message)`` with every run of whitespace (newlines included) collapsed to one space."""
    return " ".join(str(message).split())


def _report(message: object, exit_status: int, stream=None) -> NoReturn:
    print(f"error: {one_line(message)}", file=stream if stream is not None else sys.stderr, flush=True)
    sys.exit(exit_status)


@contextlib.contextmanager
def error_exit(usage_errors: tuple[type[BaseException], ...] = USAGE_ERRORS) -> Iterator[None]:
    """Context that turns known errors into ``error: <one line>`` on stderr and ``SystemExit``.

    ``usage_errors`` -> exit 2, ``TrainingDiverged`` -> exit 3, ``KeyboardInterrupt`` -> exit 130.
    Other exceptions propagate unchanged (they are bugs and deserve a traceback).
    """
    try:
        yield
    except TrainingDiverged as error:
        _report(error, EXIT_DIVERGED)
    except usage_errors as error:
        _report(str(error) or type(error).__name__, EXIT_USAGE)
    except KeyboardInterrupt as error:
        _report(str(error) or "interrupted", EXIT_INTERRUPTED)


class DeferredInterrupt:
    """Context in which SIGINT (Ctrl-C) and SIGTERM only set ``requested``; a second one raises at once.

    A training loop checks ``requested`` between iterations and stops there, with every buffer intact: on a GPU
    the compiled step consumes (donates) its input state, so an exception raised mid-iteration would leave no
    state to save. Batch schedulers (SLURM, Kubernetes) send SIGTERM some time before they kill a job. The
    second signal raises ``KeyboardInterrupt`` immediately, for a user who will not wait. Outside the main thread
    signals stay as they are (and ``requested`` stays False).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: stopping after this iteration (again to stop at once)",
              file=sys.stderr, flush=True)

    def __enter__(self) -> DeferredInterrupt:
        try:
            self._previous = {signum: signal.signal(signum, self._handle) for signum in self.SIGNALS}
        except ValueError:  # not the main thread
            self._previous = {}
        return self

    def __exit__(self, *exc_info) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


F = TypeVar("F", bound=Callable[..., Any])


def main_guard(fn: F | None = None, *, usage_errors: tuple[type[BaseException], ...] = USAGE_ERRORS):
    """Decorator form of ``error_exit``: ``@main_guard`` or ``@main_guard(usage_errors=...)``.

    The wrapped function's return value is passed through on success.
    """

    def decorate(inner: F) -> F:
        @functools.wraps(inner)
        def wrapper(*args, **kwargs):
            with error_exit(usage_errors):
                return inner(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate(fn) if fn is not None else decorate


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line ``error: ...`` and exit status 2.

    (The stock parser prints the whole usage block before its message.)
    """

    def error(self, message: str) -> NoReturn:
        _report(f"{message} (see {self.prog} --help)", EXIT_USAGE)


def check_finite(metrics: Mapping[str, Any], iteration: int) -> None:
    """Raises ``TrainingDiverged`` naming the first non-finite metric (in the mapping's order).

    Args:
      metrics: name -> scalar or array (jax or numpy); integer and boolean entries are always finite.
      iteration: the iteration these metrics came from, for the message.
    """
    for name, value in metrics.items():
        array = np.asarray(value)
        if not np.issubdtype(array.dtype, np.inexact):
            continue
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            if array.ndim == 0:
                raise TrainingDiverged(iteration, name, array.item())
            index = np.unravel_index(bad[0], array.shape)
            raise TrainingDiverged(iteration, f"{name}[{','.join(map(str, index))}]", array[index].item())


def _parse_float(text: str, what: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UsageError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{what}: {text!r} is not finite")
    return value


def _bounded_float(value: str | float, name: str, meaning: str, bound: str, within: Callable[[float], bool]) -> float:
    """``value`` as a float (parsed if a string), else UsageError "NAME (MEANING) must be BOUND, got VALUE"."""
    number = _parse_float(value, name) if isinstance(value, str) else float(value)
    if not within(number):  # a NaN fails every comparison, so it is rejected too
        raise UsageError(f"{name} ({meaning}) must be {bound}, got {value}")
    return number


def validate_beta(value: str | float) -> float:
    """The reward-normalisation step beta, checked to lie in [0, 1] (usable as argparse ``type``)."""
    return _bounded_float(value, "beta", "reward-normalisation step", "in [0, 1]", lambda beta: 0.0 <= beta <= 1.0)


def validate_omega(value: str | float) -> float:
    """The noise-sample ratio omega, checked to lie in [0, 1) (usable as argparse ``type``).

    omega = 1 would leave no policy samples for the discriminator, hence the open upper end.
    """
    return _bounded_float(value, "omega", "noise-sample ratio", "in [0, 1)", lambda omega: 0.0 <= omega < 1.0)


def validate_demo_weight(value: str | float) -> float:
    """DAPG's initial demonstration weight lambda0, checked to be >= 0 (usable as argparse ``type``)."""
    return _bounded_float(value, "demo weight", "DAPG lambda0", ">= 0", lambda weight: weight >= 0.0)


def validate_negative(value: str | float, name: str, meaning: str) -> float:
    """A finite float < 0, else UsageError naming ``name``."""
    return _bounded_float(value, name, meaning, "< 0", lambda number: math.isfinite(number) and number < 0.0)


def validate_positive(value: str | float, name: str, meaning: str) -> float:
    """A finite float > 0, else UsageError naming ``name``."""
    return _bounded_float(value, name, meaning, "> 0", lambda number: math.isfinite(number) and number > 0.0)


def validate_demo_weight_decay(value: str | float) -> float:
    """DAPG's per-iteration decay lambda1 of the demonstration weight, checked to lie in (0, 1]."""
    return _bounded_float(value, "demo weight decay", "DAPG lambda1", "in (0, 1]", lambda decay: 0.0 < decay <= 1.0)


def parse_sweep(
    text: str, validators: Mapping[str, Callable[[float], float]] | None = None
) -> tuple[str, tuple[float, ...]]:
    """Parses ``name=v1,v2,...`` into ``(name, (v1, v2, ...))``.

    Args:
      text: the flag's value.
      validators: if given, the allowed names, each with a function that checks (and may convert)
        one value, raising ``UsageError`` (e.g. ``{"beta": validate_beta, "omega": validate_omega}``).

    Raises:
      UsageError: naming the bad part (missing ``=``, unknown name, a value that is not a finite
        number or fails its validator, a repeated value).
    """
    name, sep, values_text = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise UsageError(f"sweep {text!r} is not of the form name=v1,v2,...")
    if validators is not None and name not in validators:
        raise UsageError(f"cannot sweep {name!r}; sweepable: {', '.join(sorted(validators))}")
    items = [item.strip() for item in values_text.split(",")]
    if not any(items):
        raise UsageError(f"sweep {text!r} lists no values")
    values = []
    for item in items:
        if not item:
            raise UsageError(f"sweep {text!r} has an empty value")
        value = _parse_float(item, f"sweep value for {name}")
        if validators is not None:
            value = validators[name](value)
        if value in values:
            raise UsageError(f"sweep {text!r} repeats the value {item}")
        values.append(value)
    return name, tuple(values)


def sweep_grid(sweeps: Sequence[tuple[str, Sequence[float]]]) -> list[dict[str, float]]:
    """The Cartesian product of parsed sweeps, as one ``{name: value}`` dict per configuration.

    The last sweep varies fastest; no sweeps gives one empty configuration.
    """
    names = [name for name, _ in sweeps]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise UsageError(f"--sweep given more than once for {', '.join(repeated)}")
    return [dict(zip(names, combo)) for combo in itertools.product(*(values for _, values in sweeps))]


def configuration_label(values: Mapping[str, float]) -> str:
    """A stable, human-readable name for one sweep configuration, e.g. ``beta=0.1,omega=0.5``."""
    # repr is the shortest text that round-trips, so distinct values always get distinct labels
    return ",".join(f"{name}={float(value)!r}" for name, value in values.items()) or "default"


def parse_seeds(text: str) -> tuple[int, ...]:
    """Parses ``0-4`` (inclusive), ``0,2,5`` or a mix such as ``0-2,7`` into a tuple of seeds.

    Raises:
      UsageError: for an empty list, a non-integer (negative seeds included), a seed > 2**32-1,
        a reversed range, a repeated seed or more than 65536 seeds.
    """
    seeds: dict[int, None] = {}  # insertion-ordered set
    for item in text.split(","):
        item = item.strip()
        first, dash, last = item.partition("-")
        try:
            low = int(first)
            high = int(last) if dash else low
        except ValueError:
            raise UsageError(f"seeds {text!r}: {item!r} is not a seed or a range like 0-4") from None
        if low > high:
            raise UsageError(f"seeds {text!r}: range {item!r} is reversed")
        if high > _MAX_SEED:
            raise UsageError(f"seeds {text!r}: seeds must be in [0, {_MAX_SEED}]")
        if len(seeds) + high - low + 1 > _MAX_SEED_COUNT:
            raise UsageError(f"seeds {text!r}: more than {_MAX_SEED_COUNT} seeds")
        for seed in range(low, high + 1):
            if seed in seeds:
                raise UsageError(f"seeds {text!r}: seed {seed} is repeated")
            seeds[seed] = None
    return tuple(seeds)
