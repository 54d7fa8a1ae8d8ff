from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_irl.rl.policy import (
    PolicyConfig,
    clip_log_std,
    init_policy,
    load_policy_npz,
    log_prob,
    mean_action,
    mean_kl,
    sample_action,
    save_policy_npz,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
EXPERTS = SHARED / "reference" / "dapg_policies"


def numpy_forward(arrays, obs):
    """The README's forward pass, in float32 numpy."""
    h = (obs.astype(np.float32) - arrays["in_shift"]) / (arrays["in_scale"] + np.float32(1e-8))
    h = np.tanh(h @ arrays["fc0/W"] + arrays["fc0/b"])
    h = np.tanh(h @ arrays["fc1/W"] + arrays["fc1/b"])
    return (h @ arrays["fc2/W"] + arrays["fc2/b"]) * arrays["out_scale"] + arrays["out_shift"]


@pytest.mark.parametrize("task", ["hammer", "door"])
def test_expert_mean_action_matches_numpy_forward(task):
    path = EXPERTS / f"{task}.npz"
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    params = load_policy_npz(path)
    rng = np.random.default_rng(0)
    # Observations spread over the expert's input range (3 input-std around the input mean).
    obs = (arrays["in_shift"] + 3.0 * arrays["in_scale"] * rng.standard_normal((64, arrays["in_shift"].size))).astype(
        np.float32
    )
    expected = numpy_forward(arrays, obs)
    got = np.asarray(jax.jit(mean_action)(params, obs))
    assert got.shape == (64, int(arrays["layer_sizes"][-1]))
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=1e-5)


def test_export_round_trip_has_the_expert_layout(tmp_path):
    expert_path = EXPERTS / "hammer.npz"
    out = tmp_path / "hammer_copy.npz"
    save_policy_npz(load_policy_npz(expert_path), out)
    with np.load(expert_path, allow_pickle=False) as ref, np.load(out, allow_pickle=False) as got:
        assert sorted(ref.files) == sorted(got.files)
        for key in ref.files:
            assert ref[key].dtype == got[key].dtype, key
            assert ref[key].shape == got[key].shape, key
            np.testing.assert_array_equal(ref[key], got[key], err_msg=key)


def test_own_policy_export_reloads_identically(tmp_path):
    params = init_policy(PolicyConfig(), jax.random.PRNGKey(1), 7, 3)
    params = params.replace(
        transform=params.transform.replace(in_shift=jnp.arange(7.0), in_scale=jnp.linspace(0.5, 2.0, 7))
    )
    save_policy_npz(params, tmp_path / "p.npz")
    reloaded = load_policy_npz(tmp_path / "p.npz")
    obs = jax.random.normal(jax.random.PRNGKey(2), (5, 7))
    np.testing.assert_array_equal(np.asarray(mean_action(params, obs)), np.asarray(mean_action(reloaded, obs)))
    with np.load(tmp_path / "p.npz", allow_pickle=False) as data:
        np.testing.assert_array_equal(data["layer_sizes"], [7, 32, 32, 3])
        assert str(data["activation"]) == "tanh"


def test_init_is_mjrl_like():
    config = PolicyConfig()
    params = init_policy(config, jax.random.PRNGKey(0), 10, 4)
    last = params.trainable["network"]["fc2"]
    # torch Linear init bound 1/sqrt(fan_in), scaled by 1e-2 on the last layer.
    bound = 1e-2 / np.sqrt(32)
    assert np.max(np.abs(last["kernel"])) <= bound and np.max(np.abs(last["bias"])) <= bound
    assert np.max(np.abs(last["kernel"])) > 0.5 * bound
    first = params.trainable["network"]["fc0"]["kernel"]
    assert 0.5 / np.sqrt(10) < np.max(np.abs(first)) <= 1 / np.sqrt(10)
    np.testing.assert_array_equal(params.trainable["log_std"], np.zeros(4))
    floored = init_policy(PolicyConfig(init_log_std=-5.0, min_log_std=-3.0), jax.random.PRNGKey(0), 10, 4)
    np.testing.assert_array_equal(floored.trainable["log_std"], np.full(4, -3.0))
    clipped = clip_log_std(params.replace(trainable={**params.trainable, "log_std": jnp.array([-4.0, -1, 0, 1])}), -3.0)
    np.testing.assert_array_equal(clipped.trainable["log_std"], [-3.0, -1, 0, 1])


def _random_policy(key, log_std):
    params = init_policy(PolicyConfig(hidden_sizes=(8, 8), last_layer_scale=1.0), key, 5, 3)
    return params.replace(trainable={**params.trainable, "log_std": jnp.asarray(log_std, jnp.float32)})


def test_log_prob_and_kl_match_closed_forms():
    p_old = _random_policy(jax.random.PRNGKey(0), [-0.5, 0.2, -1.0])
    p_new = _random_policy(jax.random.PRNGKey(1), [0.1, -0.3, -0.8])
    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (11, 5)))
    act = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (11, 3)))
    mu_old, mu_new = np.asarray(mean_action(p_old, obs), np.float64), np.asarray(mean_action(p_new, obs), np.float64)
    s_old = np.exp(np.asarray(p_old.trainable["log_std"], np.float64))
    s_new = np.exp(np.asarray(p_new.trainable["log_std"], np.float64))

    # log N(a; mu, diag(s^2)) via the full-covariance formula.
    cov = np.diag(s_old**2)
    diff = act - mu_old
    quad = np.einsum("bi,ij,bj->b", diff, np.linalg.inv(cov), diff)
    expected_lp = -0.5 * (quad + np.log(np.linalg.det(2 * np.pi * cov)))
    np.testing.assert_allclose(np.asarray(log_prob(p_old, obs, act)), expected_lp, rtol=1e-5, atol=1e-5)

    # KL(old || new) = 1/2 [tr(S_n^-1 S_o) + (mu_n - mu_o)^T S_n^-1 (mu_n - mu_o) - d + ln(det S_n / det S_o)].
    inv_new = np.diag(1 / s_new**2)
    d_mu = mu_new - mu_old
    kl = 0.5 * (
        np.trace(inv_new @ np.diag(s_old**2))
        + np.einsum("bi,ij,bj->b", d_mu, inv_new, d_mu)
        - 3
        + np.log(np.prod(s_new**2) / np.prod(s_old**2))
    )
    np.testing.assert_allclose(float(mean_kl(p_old, p_new, obs)), kl.mean(), rtol=1e-5)
    assert abs(float(mean_kl(p_old, p_old, obs))) < 1e-6


def test_sample_action_statistics():
    params = _random_policy(jax.random.PRNGKey(4), [-1.0, 0.0, 0.5])
    obs = jnp.ones((5,))
    samples = jax.vmap(lambda k: sample_action(params, obs, k))(jax.random.split(jax.random.PRNGKey(5), 20000))
    mean, std = np.asarray(mean_action(params, obs)), np.exp([-1.0, 0.0, 0.5])
    # 5 standard errors of the sample mean / sample std with n = 20000.
    np.testing.assert_array_less(np.abs(samples.mean(0) - mean), 5 * std / np.sqrt(20000))
    np.testing.assert_array_less(np.abs(samples.std(0) - std), 5 * std / np.sqrt(2 * 20000))
