import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from mjx_irl.rl.npg import (
    DAPGConfig,
    NPGConfig,
    conjugate_gradient,
    dapg_demo_weight,
    fisher_vector_product_fn,
    npg_step,
)
from mjx_irl.rl.policy import PolicyConfig, init_policy, log_prob, mean_action, mean_kl, sample_action

OBS, ACT = 3, 2


def tiny_policy(seed=0):
    # Full-size last layer so the mean depends on every weight (mjrl's 1e-2 scale would make F tiny there).
    params = init_policy(PolicyConfig(hidden_sizes=(4, 4), last_layer_scale=1.0), jax.random.PRNGKey(seed), OBS, ACT)
    return params.replace(trainable={**params.trainable, "log_std": jnp.array([-0.3, 0.2])})


def tiny_batch(params, n=256, seed=1):
    k_obs, k_act, k_adv = jax.random.split(jax.random.PRNGKey(seed), 3)
    obs = jax.random.normal(k_obs, (n, OBS))
    actions = sample_action(params, obs, k_act)
    # Advantages correlated with the first action dim, so the gradient has a clear direction.
    advantages = actions[:, 0] + 0.5 * jax.random.normal(k_adv, (n,))
    return obs, actions, advantages


@jax.jit
def explicit_fisher(params, obs):
    """jax.hessian of the mean KL at p_new = p_old, on flat trainable params (dense (d, d))."""
    flat, unravel = ravel_pytree(params.trainable)
    return jax.hessian(lambda f: mean_kl(params, params.replace(trainable=unravel(f)), obs))(flat)


def test_cg_solves_random_spd_system():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(10, 10)))
    a = (q * np.geomspace(1.0, 30.0, 10)) @ q.T  # SPD, condition number 30
    b = rng.normal(size=10)
    a32, b32 = jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)
    x, residual = jax.jit(conjugate_gradient, static_argnums=(0, 3))(lambda v: a32 @ v, b32, b32, 10, 1e-10)
    # 10 CG iterations are exact for a 10 x 10 system in exact arithmetic; float32 leaves ~1e-5 relative error.
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)
    # More iterations than needed: the residual test freezes the iterate instead of dividing by ~0.
    x_long, residual_long = conjugate_gradient(lambda v: a32 @ v, b32, jnp.zeros(10), 40, 1e-10)
    assert np.all(np.isfinite(np.asarray(x_long))) and float(residual_long) < 1e-8
    np.testing.assert_allclose(np.asarray(x_long), np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)
    # With no residual tolerance the curvature guard must freeze it: 200 iterations of a 10-dim system run far
    # into rounding, where p^T A p can underflow to 0 while r^T r > 0 (a NaN step on one CPU before the guard).
    x_no_tol, _ = conjugate_gradient(lambda v: a32 @ v, b32, jnp.zeros(10), 200, 0.0)
    np.testing.assert_allclose(np.asarray(x_no_tol), np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)


def test_cg_freezes_where_the_curvature_is_not_positive():
    # p^T A p = 0 from the first iteration (A = 0 on b): alpha = r^T r / 0 would make x infinite; the iterate
    # stays at x0 and the residual at b^T b.
    b = jnp.arange(1.0, 5.0)
    x, residual = conjugate_gradient(lambda v: jnp.zeros_like(v), b, jnp.ones(4), 5, 0.0)
    np.testing.assert_array_equal(np.asarray(x), np.ones(4))
    assert float(residual) == float(b @ b)


def test_fvp_equals_explicit_fisher_times_vector():
    params = tiny_policy()
    obs, _, _ = tiny_batch(params)
    flat, unravel = ravel_pytree(params.trainable)
    v = jax.random.normal(jax.random.PRNGKey(7), flat.shape)
    damping = 1e-3
    fvp = jax.jit(lambda p, o, v: fisher_vector_product_fn(p, o, damping)(v))(params, obs, v)

    hessian = np.asarray(explicit_fisher(params, obs), np.float64)
    np.testing.assert_allclose(np.asarray(fvp), hessian @ np.asarray(v) + damping * np.asarray(v), rtol=1e-4, atol=1e-5)

    # Independent outer-product (Gauss-Newton) form of the Gaussian Fisher:
    # F = mean_s J_mu(s)^T diag(sigma^-2) J_mu(s) on the network weights, 2 I on log_std, no cross terms.
    def mean_of_flat(f, o):
        return mean_action(params.replace(trainable=unravel(f)), o)

    jacobians = jax.jit(jax.vmap(jax.jacobian(mean_of_flat), in_axes=(None, 0)))
    jac = np.asarray(jacobians(flat, obs), np.float64)  # (B, act, d)
    inv_var = np.exp(-2 * np.asarray(params.trainable["log_std"], np.float64))
    fisher = np.einsum("bad,a,bae->de", jac, inv_var, jac) / obs.shape[0]
    indicator = {"network": jax.tree.map(jnp.zeros_like, params.trainable["network"]), "log_std": jnp.ones(ACT)}
    log_std_index = np.asarray(ravel_pytree(indicator)[0], bool)
    fisher[np.ix_(log_std_index, log_std_index)] += 2 * np.eye(ACT)
    np.testing.assert_allclose(np.asarray(fvp), fisher @ np.asarray(v) + damping * np.asarray(v), rtol=1e-3, atol=1e-5)


def dense_reference_step(params, obs, actions, advantages, delta, damping, demo=None):
    """mjrl's update in float64 numpy with an exact solve of the explicit Fisher (no CG)."""
    flat, unravel = ravel_pytree(params.trainable)
    per_sample = jax.vmap(jax.grad(lambda f, o, a: log_prob(params.replace(trainable=unravel(f)), o, a)), (None, 0, 0))
    per_sample = jax.jit(per_sample)
    grads = np.asarray(per_sample(flat, obs, actions), np.float64)
    adv = np.asarray(advantages, np.float64)
    adv = (adv - adv.mean()) / (adv.std() + 1e-6)
    if demo is None:
        g = (grads * adv[:, None]).mean(0)
    else:
        demo_obs, demo_act, weight = demo
        demo_grads = np.asarray(per_sample(flat, demo_obs, demo_act), np.float64)
        all_grads = np.concatenate([grads, demo_grads])
        all_adv = 1e-2 * np.concatenate([adv / (adv.std() + 1e-8), weight * np.ones(len(demo_obs))])
        sample_coef = all_adv.shape[0] / adv.shape[0]
        g = sample_coef * (all_grads * all_adv[:, None]).mean(0)
    fisher = np.asarray(explicit_fisher(params, obs), np.float64) + damping * np.eye(flat.size)
    x = np.linalg.solve(fisher, g)
    alpha = np.sqrt(abs(delta / (g @ x + 1e-20)))
    return alpha * x


@pytest.mark.parametrize("with_demos,initial_guess", [(False, "gradient"), (True, "gradient"), (True, "zero")])
def test_npg_step_matches_dense_reference(with_demos, initial_guess):
    params = tiny_policy()
    obs, actions, advantages = tiny_batch(params)
    # Damping 1e-2 and many CG iterations make the float32 CG solve accurate, so this checks the update rule
    # (gradient weighting, step size) rather than CG's truncation; then CG's start does not matter.
    config = NPGConfig(normalized_step_size=0.05, cg_iterations=200, cg_damping=1e-2, cg_residual_tol=0.0,
                       cg_initial_guess=initial_guess)
    demo = None
    if with_demos:
        demo_obs = jax.random.normal(jax.random.PRNGKey(11), (40, OBS))
        demo_act = jax.random.normal(jax.random.PRNGKey(12), (40, ACT))
        demo = (demo_obs, demo_act, 0.3)
    step = jax.jit(lambda p, *a: npg_step(config, p, *a))
    new_params, metrics = step(params, obs, actions, advantages, *(demo or ()))
    got = ravel_pytree(new_params.trainable)[0] - ravel_pytree(params.trainable)[0]
    expected = dense_reference_step(params, obs, actions, advantages, 0.05, 1e-2, demo)
    np.testing.assert_allclose(np.asarray(got), expected, rtol=2e-3, atol=2e-5 * np.abs(expected).max())
    assert np.isfinite(float(metrics["step_size"]))


def test_npg_step_kl_is_half_the_normalized_step_size():
    # KL(theta + s) = 1/2 s^T F s + O(|s|^3) and the step is scaled so that s^T F s ~= delta, so the
    # measured KL is ~= delta / 2 (mjrl: "normalized step size ... twice the desired KL distance").
    # The cubic remainder shrinks with delta: within 30% at the paper's delta = 0.1, within 10% at 0.001
    # (measured ratios KL / (delta / 2) on this problem: 0.82 and 0.97).
    # Default CG settings (10 iterations, damping 1e-4) are used, as in training; delta is a traced
    # (vmapped) hyperparameter here.
    params = tiny_policy()
    obs, actions, advantages = tiny_batch(params, n=512)
    deltas = jnp.array([0.1, 0.001])

    def step_kl(delta):
        config = dataclasses.replace(NPGConfig(), normalized_step_size=delta)
        return npg_step(config, params, obs, actions, advantages)[1]["mean_kl"]

    kls = np.asarray(jax.jit(jax.vmap(step_kl))(deltas))
    for delta, tolerance, kl in zip([0.1, 0.001], [0.3, 0.1], kls):
        assert abs(kl - delta / 2) < tolerance * delta / 2, (delta, kl)


def test_truncated_cg_from_zero_keeps_the_quadratic_identity():
    # From x_0 = 0, every CG iterate minimises 1/2 x^T A x - b^T x over a Krylov space containing itself, so
    # x_k^T A x_k = b^T x_k at every k, solved or not; from x_0 = b it does not hold. Condition number 1e4.
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(40, 40)))
    a = jnp.asarray((q * np.geomspace(1.0, 1e4, 40)) @ q.T, jnp.float32)
    b = jnp.asarray(rng.normal(size=40), jnp.float32)
    for iterations in (1, 3, 8):
        x, _ = conjugate_gradient(lambda v: a @ v, b, jnp.zeros(40), iterations, 0.0)
        np.testing.assert_allclose(float(x @ a @ x), float(b @ x), rtol=1e-3)
        x_from_b, _ = conjugate_gradient(lambda v: a @ v, b, b, iterations, 0.0)
        assert float(x_from_b @ a @ x_from_b) > 10 * abs(float(b @ x_from_b)), iterations


def test_npg_step_from_zero_keeps_the_kl_at_a_small_std():
    # The Fisher of the mean grows as 1/std^2. At std 0.01 (Fisher ~1e4) mjrl's start x_0 = g leaves a
    # residual of size F g that 3 CG iterations cannot remove, so x^T F x >> g^T x and the step normalised
    # by g^T x overshoots the KL delta / 2 many times over (relocate at 10 iterations: KL 18 for 0.05,
    # experiments/RESULTS.md 2026-12-18). From x_0 = 0 the KL stays at delta / 2 (30 %, as the test above).
    params = tiny_policy()
    params = params.replace(trainable={**params.trainable, "log_std": jnp.log(jnp.array([0.01, 0.02]))})
    obs, actions, advantages = tiny_batch(params, n=512)
    delta = 0.1

    def step_kl(initial_guess):
        config = NPGConfig(normalized_step_size=delta, cg_iterations=3, cg_initial_guess=initial_guess)
        return float(jax.jit(lambda p: npg_step(config, p, obs, actions, advantages)[1]["mean_kl"])(params))

    assert step_kl("gradient") > 10 * delta / 2
    assert abs(step_kl("zero") - delta / 2) < 0.3 * delta / 2


def test_npg_config_rejects_an_unknown_initial_guess():
    with pytest.raises(ValueError, match="cg_initial_guess"):
        NPGConfig(cg_initial_guess="previous")
    with pytest.raises(ValueError, match="cg_iterations"):
        NPGConfig(cg_iterations=0)


def test_dapg_demo_weight_decays_with_traced_iteration():
    config = DAPGConfig(lambda0=0.1, lambda1=0.95)
    weights = jax.jit(jax.vmap(lambda k: dapg_demo_weight(config, k)))(jnp.arange(5))
    np.testing.assert_allclose(np.asarray(weights), 0.1 * 0.95 ** np.arange(5), rtol=1e-6)
