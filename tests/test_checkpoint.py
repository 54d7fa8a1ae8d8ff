"""Checkpoints: round trips, damage detection and fallback, and bit-for-bit resume of a fake trainer.

The file doubles as the fake trainer's script (``python tests/test_checkpoint.py OUT TOTAL SLEEP``),
so the SIGKILL test can kill a real process mid-run.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjx_irl import checkpoint, cli, runlog
from child_process import metrics_rows, wait_until

REPO_ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------------
# a fake trainer with the TrainState features that matter: nested params, both kinds of PRNG key,
# integer counters, a zero-size buffer


@struct.dataclass
class FakeTrainState:
    params: dict  # {"w": (4, 3) float32, "b": (3,) float32}
    buffer: jax.Array  # (8, 3) float32
    empty: jax.Array  # (0, 3) float32
    rng: jax.Array  # () typed key (jax.random.key)
    legacy_rng: jax.Array  # (2,) uint32 (jax.random.PRNGKey)
    updates: jax.Array  # () int32


@dataclasses.dataclass(frozen=True)
class FakeConfig:
    learning_rate: float = 0.1
    hidden_sizes: tuple[int, ...] = (4, 3)


def fake_init(key: jax.Array) -> FakeTrainState:
    w_key, b_key, rng = jax.random.split(key, 3)
    return FakeTrainState(
        params={"w": jax.random.normal(w_key, (4, 3)), "b": jax.random.normal(b_key, (3,))},
        buffer=jnp.zeros((8, 3)),
        empty=jnp.zeros((0, 3)),
        rng=rng,
        legacy_rng=jax.random.PRNGKey(7),
        updates=jnp.int32(0),
    )


@jax.jit
def fake_train_step(state: FakeTrainState) -> tuple[FakeTrainState, dict[str, jax.Array]]:
    rng, noise_key = jax.random.split(state.rng)
    legacy_rng, row_key = jax.random.split(state.legacy_rng)
    w = 0.9 * state.params["w"] + 0.1 * jax.random.normal(noise_key, (4, 3))
    b = state.params["b"] - 0.1 * jnp.tanh(state.params["b"])
    row = jax.random.uniform(row_key, (3,))
    buffer = state.buffer.at[state.updates % 8].set(row)
    metrics = {
        "discriminator_loss": jnp.mean(w**2),
        "success_rate": jnp.mean(w > 0),
        "buffer_mean": jnp.mean(buffer),
        "updates": state.updates + 1,
    }
    new_state = FakeTrainState({"w": w, "b": b}, buffer, state.empty, rng, legacy_rng, state.updates + 1)
    return new_state, metrics


def fake_run(out: Path, total: int, *, stop_after: int | None = None, every: int = 3, sleep: float = 0.0):
    """Runs (or resumes) the fake trainer in ``out`` up to ``total`` iterations, as run.py will.

    Returns (final state, iteration it started from).
    """
    run_dir = runlog.prepare_run_dir(out, resume=True)
    config = FakeConfig()
    runlog.write_config(run_dir, config)
    key = jax.random.key(0)
    restored = checkpoint.restore_latest(run_dir.checkpoint_dir, jax.eval_shape(fake_init, key))
    state, start = (restored.state, restored.step) if restored else (fake_init(key), 0)
    with runlog.MetricsWriter(run_dir, completed_iterations=start, tensorboard=False) as writer:
        for iteration in range(start, total if stop_after is None else stop_after):
            state, metrics = fake_train_step(state)
            writer.write(iteration, metrics)
            cli.check_finite(metrics, iteration)
            if checkpoint.checkpoint_due(iteration + 1, every=every, total_iterations=total):
                checkpoint.save_checkpoint(run_dir.checkpoint_dir, iteration + 1, state, config=config, keep=3)
            time.sleep(sleep)
    return state, start


def _assert_states_identical(a, b) -> None:
    """Bit-for-bit equality of two pytrees, leaf types and key implementations included."""
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    assert tree_a == tree_b
    for x, y in zip(leaves_a, leaves_b):
        assert type(x) is type(y)
        if not hasattr(x, "dtype"):  # a Python scalar
            assert x == y
            continue
        assert x.dtype == y.dtype and x.shape == y.shape
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert jax.random.key_impl(x) == jax.random.key_impl(y)
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), strict=True)


def _step_names(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# --------------------------------------------------------------------------------------------------
# basics


def test_checkpoint_due_every_n_and_at_the_end():
    due = [n for n in range(0, 11) if checkpoint.checkpoint_due(n, every=3, total_iterations=10)]
    assert due == [3, 6, 9, 10]
    assert [n for n in range(0, 5) if checkpoint.checkpoint_due(n, every=1, total_iterations=4)] == [1, 2, 3, 4]


def test_round_trip_of_every_leaf_kind(tmp_path):
    state = {
        "typed_rbg": jax.random.split(jax.random.key(1, impl="rbg"), 2),
        "typed_default": jax.random.key(5),
        "legacy": jax.random.PRNGKey(3),
        "f32": jnp.linspace(-1.0, 1.0, 6).reshape(2, 3),
        "bf16": jnp.array([1.5, -2.25], jnp.bfloat16),
        "flag": jnp.array([True, False]),
        "empty": jnp.zeros((0, 4), jnp.int32),
        "numpy64": np.array([np.pi, np.e]),
        "python": 2.5,
    }
    checkpoint.save_checkpoint(tmp_path, 4, state, config=FakeConfig())
    restored = checkpoint.restore_latest(tmp_path, state)
    assert restored.step == 4 and restored.meta["config"] == {"learning_rate": 0.1, "hidden_sizes": [4, 3]}
    _assert_states_identical(restored.state, state)
    # an abstract template (jax.eval_shape) works for jax leaves and gives jax arrays back
    jax_only = {k: v for k, v in state.items() if k not in ("numpy64", "python")}
    checkpoint.save_checkpoint(tmp_path / "abstract", 1, jax_only)
    restored = checkpoint.restore_latest(tmp_path / "abstract", jax.eval_shape(lambda: jax_only))
    _assert_states_identical(restored.state, jax_only)


def test_keep_last_and_drop_checkpoints_of_an_abandoned_longer_run(tmp_path):
    state = {"x": jnp.arange(3.0)}
    for step in range(1, 6):
        checkpoint.save_checkpoint(tmp_path, step, {"x": state["x"] + step}, keep=2)
    assert _step_names(tmp_path) == ["step_00000004", "step_00000005"]
    checkpoint.save_checkpoint(tmp_path, 3, state, keep=2)  # resumed from 3: 4 and 5 are a dead timeline
    assert _step_names(tmp_path) == ["step_00000003"]
    checkpoint.save_checkpoint(tmp_path, 3, {"x": state["x"] * 2}, keep=2)  # re-saving a step replaces it
    np.testing.assert_array_equal(checkpoint.restore_latest(tmp_path, state).state["x"], [0.0, 2.0, 4.0])
    assert _step_names(tmp_path) == ["step_00000003"]


def test_restore_with_nothing_there_and_with_a_mismatched_template(tmp_path):
    template = fake_init(jax.random.key(0))
    assert checkpoint.restore_latest(tmp_path / "missing", template) is None
    assert checkpoint.restore_latest(tmp_path, template) is None
    checkpoint.save_checkpoint(tmp_path, 1, template)
    wrong_shape = template.replace(params={"w": jnp.zeros((4, 4)), "b": template.params["b"]})
    with pytest.raises(checkpoint.CheckpointError, match=r"does not fit .*leaf \.params\['w'\]"):
        checkpoint.restore_latest(tmp_path, wrong_shape)
    legacy_for_typed = template.replace(rng=jax.random.PRNGKey(0))
    with pytest.raises(checkpoint.CheckpointError, match=r"leaf \.rng"):
        checkpoint.restore_latest(tmp_path, legacy_for_typed)
    with pytest.raises(checkpoint.CheckpointError, match="it has 7 leaves, the current state 5"):
        checkpoint.restore_latest(tmp_path, {"a": template.params, "b": template.buffer, "c": (1, 2)})


# --------------------------------------------------------------------------------------------------
# damaged checkpoints


def _three_checkpoints(directory: Path):
    states = [fake_init(jax.random.key(seed)) for seed in range(3)]
    for step, state in enumerate(states, start=1):
        checkpoint.save_checkpoint(directory, step, state)
    return states


def _largest_data_file(step_dir: Path) -> Path:
    return max((p for p in (step_dir / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _delete(path: Path) -> None:
    path.unlink()


def _flip_a_byte(path: Path) -> None:  # same size: only the checksum can tell
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage, target, reason",
    [
        (_truncate, _largest_data_file, "bytes, expected"),
        (_delete, _largest_data_file, "is missing"),
        (_flip_a_byte, _largest_data_file, "fails its sha256 checksum"),
        (_flip_a_byte, lambda d: d / "meta.json", "meta.json fails its sha256 checksum"),
        (_delete, lambda d: d / "manifest.json", "manifest.json is missing"),
        (_truncate, lambda d: d / "manifest.json", "manifest.json is unreadable"),
    ],
)
def test_damaged_newest_checkpoint_is_reported_and_the_previous_one_used(tmp_path, damage, target, reason):
    states = _three_checkpoints(tmp_path)
    newest = tmp_path / "step_00000003"
    damage(target(newest))
    with pytest.warns(UserWarning, match="skipping damaged checkpoint") as record:
        restored = checkpoint.restore_latest(tmp_path, states[0])
    (message,) = [str(w.message) for w in record]
    assert str(newest) in message and reason in message
    assert restored.step == 2
    _assert_states_identical(restored.state, states[1])


def test_half_written_save_is_reported_ignored_and_cleaned_up(tmp_path):
    states = _three_checkpoints(tmp_path)
    # what a save killed before its rename leaves: a temporary directory with a partial state
    partial = tmp_path / ".tmp-step_00000004-0123abcd"
    (partial / "state").mkdir(parents=True)
    (partial / "state" / "_METADATA").write_text('{"tree_meta')
    with pytest.warns(UserWarning, match="ignoring unfinished checkpoint save") as record:
        restored = checkpoint.restore_latest(tmp_path, states[0])
    assert any(str(partial) in str(w.message) for w in record)
    assert restored.step == 3
    _assert_states_identical(restored.state, states[2])
    checkpoint.save_checkpoint(tmp_path, 4, states[0])
    assert not partial.exists() and _step_names(tmp_path) == ["step_00000002", "step_00000003", "step_00000004"]


def test_all_checkpoints_damaged_is_an_error_not_a_fresh_start(tmp_path):
    states = _three_checkpoints(tmp_path)
    for step in (1, 2, 3):
        _delete(tmp_path / f"step_{step:08d}" / "manifest.json")
    with pytest.warns(UserWarning), pytest.raises(checkpoint.CheckpointError, match="all 3 are damaged"):
        checkpoint.restore_latest(tmp_path, states[0])
    assert issubclass(checkpoint.CheckpointError, cli.UsageError)  # exit 2 through main_guard


# --------------------------------------------------------------------------------------------------
# resume = uninterrupted, bit for bit


def test_stop_and_resume_matches_the_uninterrupted_run(tmp_path):
    straight, start = fake_run(tmp_path / "straight", 10)
    assert start == 0

    _, start = fake_run(tmp_path / "resumed", 10, stop_after=5)  # stopped after 5: last checkpoint at 3
    assert start == 0 and len(runlog.read_metrics(tmp_path / "resumed" / "metrics.jsonl")) == 5
    resumed, start = fake_run(tmp_path / "resumed", 10)
    assert start == 3

    _assert_states_identical(resumed, straight)
    for name in ("metrics.jsonl", "metrics.csv", "config.json"):
        assert (tmp_path / "resumed" / name).read_bytes() == (tmp_path / "straight" / name).read_bytes(), name
    assert [row["iteration"] for row in runlog.read_metrics(tmp_path / "resumed" / "metrics.jsonl")] == list(range(10))
    for run in ("straight", "resumed"):
        assert _step_names(tmp_path / run / "checkpoints") == ["step_00000006", "step_00000009", "step_00000010"]
    # the final checkpoint holds the final state
    final = checkpoint.restore_latest(tmp_path / "resumed" / "checkpoints", straight)
    assert final.step == 10 and final.meta["step"] == 10
    _assert_states_identical(final.state, straight)


def test_sigkill_mid_run_then_resume_matches_the_uninterrupted_run(tmp_path):
    total = 16
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    child = subprocess.Popen(
        [sys.executable, __file__, str(out), str(total), "0.15"], env=env, cwd=REPO_ROOT, stderr=subprocess.PIPE
    )
    try:
        wait_until(child, lambda: (out / "checkpoints" / "step_00000006").exists() and metrics_rows(out) >= 7, 25,
                   "sixth checkpoint and seventh iteration")
        child.send_signal(signal.SIGKILL)
        _, stderr = child.communicate(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL, stderr.decode()
    written = runlog.read_metrics(out / "metrics.jsonl")
    assert 7 <= len(written) < total  # killed mid-run, not after it

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the kill may have hit a save: its temporary directory is reported
        resumed, start = fake_run(out, total)
    assert 6 <= start < total
    straight, _ = fake_run(tmp_path / "straight", total)
    _assert_states_identical(resumed, straight)
    assert (out / "metrics.jsonl").read_bytes() == (tmp_path / "straight" / "metrics.jsonl").read_bytes()
    assert (out / "metrics.csv").read_bytes() == (tmp_path / "straight" / "metrics.csv").read_bytes()


if __name__ == "__main__":
    out_arg, total_arg, sleep_arg = sys.argv[1:4]
    fake_run(Path(out_arg), int(total_arg), sleep=float(sleep_arg))
