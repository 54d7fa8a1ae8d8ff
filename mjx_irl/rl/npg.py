"""Natural policy gradient with conjugate gradient, and its DAPG demo augmentation (mjrl ``npg_cg.py``,
``dapg.py``, ``utils/cg_solve.py``).

All of it works on the flattened trainable parameters theta (``jax.flatten_util.ravel_pytree``).

Update (one iteration)::

  A_hat_i = (A_i - mean(A)) / (std(A) + 1e-6)                    policy-sample advantages, i = 1..N
  g       = 1/N sum_i grad log pi(a_i|s_i) A_hat_i                   (NPG)
  g       = 1/N [ sum_i grad log pi(a_i|s_i) w_i + sum_j grad log pi(a*_j|s*_j) w* ]   (DAPG)
            with w_i = 1e-2 A_hat_i / (std(A_hat) + 1e-8),  w* = 1e-2 lambda0 lambda1^k,
            (s*_j, a*_j) the M demo pairs, k the iteration; this is mjrl's
            ``sample_coef * flat_vpg`` with sample_coef = (N + M) / N.
  F v     = Hessian of mean_s KL(pi_old || pi_theta) at theta = theta_old, times v  (never materialised)
  x       ~= (F + damping I)^-1 g                                    (CG, 10 iterations, x_0 = g as mjrl)
  alpha   = sqrt(|delta / (g^T x + 1e-20)|)
  theta  <- theta + alpha x

Since KL(theta + s) ~= 1/2 s^T F s, the step's KL is about 1/2 alpha^2 x^T F x ~= delta / 2: mjrl calls
delta the "normalized step size ... twice the desired KL distance". The 1e-2 factor of DAPG and the scale
of g cancel in alpha x; they only matter through CG's residual tolerance, kept for fidelity.

That KL holds only while g^T x ~= x^T F x, i.e. while CG has nearly solved the system. mjrl's start x_0 = g
leaves the residual r_0 = g - F g, of the size of F g: harmless while F's eigenvalues are O(1-10) (a
policy std of 0.3), but the mean's Fisher grows as 1/std^2, and at std 0.01 ten iterations end with
||F x - g|| ~ 430 ||g|| and x^T F x ~ 380 g^T x, so the step takes a KL of ~18 instead of 0.05 (relocate,
experiments/RESULTS.md, 2026-12-18). From x_0 = 0 every CG iterate has x^T F x = g^T x exactly (in exact
arithmetic: x_k minimises 1/2 x^T F x - g^T x over a Krylov space that contains x_k itself), so the
normalised step takes KL delta / 2 however few iterations ran: ``cg_initial_guess="zero"``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from mjx_irl.rl.policy import PolicyParams, log_prob, mean_kl

# mjrl dapg.py multiplies all DAPG sample weights by this constant.
DAPG_WEIGHT_SCALE = 1e-2
# CG's first iterate x_0: the gradient (mjrl) or zero (NPGConfig.cg_initial_guess).
CG_INITIAL_GUESSES = ("gradient", "zero")


@dataclasses.dataclass(frozen=True)
class NPGConfig:
    normalized_step_size: float = 0.1  # DAPG paper (Rajeswaran et al. 2018); hand_dapg's example dapg.txt uses 0.05
    cg_iterations: int = 10  # mjrl npg_cg.py FIM_invert_args['iters']
    # "gradient": x_0 = g (mjrl npg_cg.py, cg_solve(..., x_0=vpg_grad)); "zero": x_0 = 0 (module docstring)
    cg_initial_guess: str = "gradient"
    cg_damping: float = 1e-4  # mjrl npg_cg.py FIM_invert_args['damping'], F v + damping v
    cg_residual_tol: float = 1e-10  # mjrl cg_solve.py residual_tol (on r^T r)
    advantage_eps: float = 1e-6  # mjrl process_samples / dapg.py: (A - mean) / (std + 1e-6)

    def __post_init__(self):
        if self.cg_initial_guess not in CG_INITIAL_GUESSES:
            raise ValueError(f"cg_initial_guess must be one of {CG_INITIAL_GUESSES}, got {self.cg_initial_guess!r}")
        if self.cg_iterations < 1:
            raise ValueError(f"cg_iterations must be >= 1, got {self.cg_iterations}")


@dataclasses.dataclass(frozen=True)
class DAPGConfig:
    lambda0: float = 0.1  # DAPG paper (Rajeswaran et al. 2018), Sec. 4 (IRL authors' code: 0.01; hand_dapg dapg.txt: 0.01)
    lambda1: float = 0.95  # DAPG paper (Rajeswaran et al. 2018), Sec. 4 (IRL authors' code: 0.99)


def dapg_demo_weight(config: DAPGConfig, iteration: jax.Array | int) -> jax.Array:
    """lambda0 * lambda1 ** k; ``iteration`` k may be a traced integer."""
    k = jnp.asarray(iteration, jnp.float32)
    return jnp.asarray(config.lambda0, jnp.float32) * jnp.power(jnp.asarray(config.lambda1, jnp.float32), k)


def conjugate_gradient(
    matvec: Callable[[jax.Array], jax.Array],
    b: jax.Array,
    x0: jax.Array,
    num_iterations: int,
    residual_tol: float = 1e-10,
) -> tuple[jax.Array, jax.Array]:
    """Approximately solve A x = b for symmetric positive definite A given by ``matvec``.

    Standard CG (as mjrl ``cg_solve``): r = b - A x, p = r; repeat
    alpha = r^T r / p^T A p, x += alpha p, r -= alpha A p, p = r + (r'^T r' / r^T r) p,
    freezing the iterate once r^T r <= residual_tol (mjrl breaks out of the loop; we keep the fixed trip
    count that jit needs and mask the updates). It also freezes where p^T A p is not positive: once the
    residual is down to rounding, float32 can underflow p^T A p to 0 while r^T r > 0, and alpha = r^T r / 0
    would turn x into inf/NaN (seen with residual_tol 0 and 200 iterations on one CPU; A is SPD, so a
    non-positive curvature is rounding, never information).

    Returns:
      x (d,) and the final squared residual r^T r ().
    """
    r = b - matvec(x0)

    def body(carry, _):
        x, r, p, rdotr = carry
        ap = matvec(p)
        curvature = jnp.dot(p, ap)
        converged = (rdotr <= residual_tol) | ~(curvature > 0.0)
        step = rdotr / jnp.where(converged, 1.0, curvature)
        x_new = x + step * p
        r_new = r - step * ap
        rdotr_new = jnp.dot(r_new, r_new)
        p_new = r_new + (rdotr_new / jnp.where(converged, 1.0, rdotr)) * p
        keep = lambda old, new: jnp.where(converged, old, new)  # noqa: E731
        return (keep(x, x_new), keep(r, r_new), keep(p, p_new), keep(rdotr, rdotr_new)), None

    (x, _, _, rdotr), _ = jax.lax.scan(body, (x0, r, r, jnp.dot(r, r)), None, length=num_iterations)
    return x, rdotr


def _with_flat_trainable(params: PolicyParams) -> tuple[jax.Array, Callable[[jax.Array], PolicyParams]]:
    flat, unravel = ravel_pytree(params.trainable)
    return flat, lambda f: params.replace(trainable=unravel(f))


def fisher_vector_product_fn(
    params: PolicyParams, obs: jax.Array, damping: float | jax.Array = 0.0
) -> Callable[[jax.Array], jax.Array]:
    """v -> F v + damping v, F the Hessian of mean_kl(params, params(theta), obs) at theta = params.

    Forward-over-reverse (``jax.linearize`` of ``jax.grad``): the gradient graph is built once and each
    product costs about one extra forward/backward pass. obs: (B, obs_dim); v: (d,) flat trainable params.
    """
    flat, with_flat = _with_flat_trainable(params)
    anchor = jax.lax.stop_gradient(params)
    kl_gradient = jax.grad(lambda f: mean_kl(anchor, with_flat(f), obs))
    _, hessian_vector = jax.linearize(kl_gradient, flat)
    return lambda v: hessian_vector(v) + damping * v


def normalize_advantages(advantages: jax.Array, eps: float = 1e-6) -> jax.Array:
    """(A - mean(A)) / (std(A) + eps) over all samples."""
    return (advantages - jnp.mean(advantages)) / (jnp.std(advantages) + eps)


def policy_gradient(
    params: PolicyParams, obs: jax.Array, actions: jax.Array, weights: jax.Array, num_policy_samples: int
) -> jax.Array:
    """Flat (1 / num_policy_samples) sum_i w_i grad log pi(a_i | s_i).

    obs (B, obs_dim), actions (B, act_dim), weights (B,) -> (d,).
    """
    flat, with_flat = _with_flat_trainable(params)
    objective = lambda f: jnp.sum(weights * log_prob(with_flat(f), obs, actions)) / num_policy_samples  # noqa: E731
    return jax.grad(objective)(flat)


def npg_step(
    config: NPGConfig,
    params: PolicyParams,
    obs: jax.Array,
    actions: jax.Array,
    advantages: jax.Array,
    demo_obs: jax.Array | None = None,
    demo_actions: jax.Array | None = None,
    demo_weight: jax.Array | float = 0.0,
) -> tuple[PolicyParams, dict[str, jax.Array]]:
    """One NPG (``demo_obs is None``) or DAPG step; see the module docstring for the update.

    Args:
      obs: (N, obs_dim), actions: (N, act_dim), advantages: (N,) flattened policy samples.
      demo_obs: (M, obs_dim), demo_actions: (M, act_dim) demonstration pairs, or None for plain NPG.
      demo_weight: lambda0 * lambda1^k (``dapg_demo_weight``); may be traced.

    Returns:
      the stepped params (log_std not yet floored: see ``policy.clip_log_std``) and metrics
      {"step_size" alpha, "npg_g_finv_g" g^T x, "mean_kl" measured KL(old || new), "cg_residual",
       "surrogate_improvement" change of mean(pi_new/pi_old A_hat)}.
    """
    num_samples = obs.shape[0]
    normalized = normalize_advantages(advantages, config.advantage_eps)
    if demo_obs is None:
        gradient = policy_gradient(params, obs, actions, normalized, num_samples)
    else:
        demo_weights = jnp.broadcast_to(jnp.asarray(demo_weight, normalized.dtype), (demo_obs.shape[0],))
        weights = DAPG_WEIGHT_SCALE * jnp.concatenate([normalized / (jnp.std(normalized) + 1e-8), demo_weights])
        gradient = policy_gradient(
            params,
            jnp.concatenate([obs, demo_obs]),
            jnp.concatenate([actions, demo_actions]),
            weights,
            num_samples,
        )

    fvp = fisher_vector_product_fn(params, obs, config.cg_damping)
    initial_guess = gradient if config.cg_initial_guess == "gradient" else jnp.zeros_like(gradient)
    direction, residual = conjugate_gradient(fvp, gradient, initial_guess, config.cg_iterations,
                                             config.cg_residual_tol)
    g_finv_g = jnp.dot(gradient, direction)
    step_size = jnp.sqrt(jnp.abs(config.normalized_step_size / (g_finv_g + 1e-20)))

    flat, with_flat = _with_flat_trainable(params)
    new_params = with_flat(flat + step_size * direction)

    log_ratio = log_prob(new_params, obs, actions) - log_prob(params, obs, actions)
    metrics = {
        "step_size": step_size,
        "npg_g_finv_g": g_finv_g,
        "mean_kl": mean_kl(params, new_params, obs),
        "cg_residual": residual,
        "surrogate_improvement": jnp.mean(jnp.exp(log_ratio) * normalized) - jnp.mean(normalized),
    }
    return new_params, metrics
