"""DAgger (Ross, Gordon & Bagnell, "A reduction of imitation learning and structured prediction to no-regret
online learning", AISTATS 2011): distil a state-feedback expert into a DAPG-size policy.

Relocate has no released expert here. Its scripted controller (``mjx_irl.scripted``) succeeds from the
simulator's full state, including velocities the policy does not observe; behaviour cloning of its episodes
alone drifts off them (compounding errors), so the cloned policy rarely succeeds. DAgger labels the states the
learner itself reaches with the expert's action, in the reference env (CPU MuJoCo):

    D_0 = the (observation, action) pairs of initial_episodes of the expert's own episodes
    for k = 0 .. rounds - 1:
        pi_k = behaviour cloning on D_k, from the same initial weights every round
        run episodes_per_round episodes; each step executes the expert's action with probability
            beta_k = beta_decay ** (k + 1), else pi_k's mean action; every visited state is labelled with the
            expert's action there:  D_{k+1} = D_k + those pairs
    return pi_rounds = behaviour cloning on D_rounds

With ``action_noise_std`` > 0 every executed action, the expert's or the learner's, gets independent Gaussian
noise of that std before it is clipped, and the labels stay the expert's noise-free actions there: DART
(Laskey, Lee, Fox, Dragan & Goldberg, "DART: noise injection for robust imitation learning", CoRL 2017). The
data then cover the states a noisy policy reaches, so a clone of them can recover from exploration noise (why
relocate needs it: experiments/RESULTS.md, warm-start section of 2026-12-18).

The returned policy is a 2 x 32 tanh Gaussian MLP like DAPG's, so its own successful rollouts (``python -m
mjx_irl.demos generate --policy``) are demonstrations a DAPG policy can clone, by construction.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.rl.bc import BCConfig, behavior_cloning
from mjx_irl.rl.policy import PolicyConfig, PolicyParams, init_policy, mean_action


@dataclasses.dataclass(frozen=True)
class DAggerConfig:
    """Defaults: relocate's, set for the scripted controller's distillation on 2026-12-17 (RESULTS.md)."""

    initial_episodes: int = 25  # the expert's own episodes in D_0 (reset seeds 0 ..): DAPG's 25 demonstrations
    rounds: int = 12  # set on 2026-12-17: success passed 0.9 in rounds 8-12 (RESULTS.md, relocate's history)
    episodes_per_round: int = 20  # set on 2026-12-17 (a 4,000-pair round: fits in about 40 s on 2 cores)
    beta_decay: float = 0.5  # expert share beta_k = decay^(k+1): Ross et al.'s geometric schedule, p = 0.5
    bc_epochs: int = 60  # set on 2026-12-17 (40 epochs: MSE 0.0016 on D_0; the DAPG warm start's 5 left 0.0057)
    evaluation_episodes: int = 20  # mean-action reference episodes per round; they draw no training randomness
    seed: int = 0  # initial weights, minibatches, expert-or-learner draws; learner resets 10000 + 1000 k + i
    evaluation_seed: int = 500  # evaluation resets evaluation_seed + i, apart from every training reset
    action_noise_std: float = 0.0  # 0: DAgger as Ross et al.; > 0: DART's noise on executed actions (docstring)

    def __post_init__(self):
        if not (math.isfinite(self.action_noise_std) and self.action_noise_std >= 0.0):
            raise ValueError(f"action_noise_std must be finite and >= 0, got {self.action_noise_std}")


@dataclasses.dataclass
class Episode:
    """One learner episode: observations (T, obs_dim) before each step and the expert's actions there
    (T, act_dim)."""

    observations: np.ndarray
    expert_actions: np.ndarray


def labelled_episode(env, make_expert: Callable[..., Any], learner: Callable[[np.ndarray], np.ndarray],
                     expert_share: float, reset_seed: int, horizon: int, rng: np.random.Generator,
                     action_noise_std: float = 0.0) -> Episode:
    """An episode from ``env.reset(seed=reset_seed)`` that executes the expert's action with probability
    ``expert_share`` (one draw of ``rng`` per step, none when the share is 0 or 1) and ``learner(obs)``
    otherwise, plus N(0, action_noise_std^2) noise per dim (drawn from ``rng`` after the share, none when the
    std is 0), clipped to [-1, 1]; every state is labelled with the expert's noise-free action.
    ``make_expert(env).act()`` gives the expert's action (A,) for the env's current state."""
    obs, _ = env.reset(seed=reset_seed)
    expert = make_expert(env)
    observations, labels = [], []
    for _ in range(horizon):
        # float32, clipped: the actions plan_episode executes and the demonstration files store
        label = np.clip(expert.act(), -1.0, 1.0).astype(np.float32)
        observations.append(obs)
        labels.append(label)
        use_expert = expert_share >= 1.0 or (expert_share > 0.0 and rng.random() < expert_share)
        executed = label if use_expert else learner(obs)
        if action_noise_std > 0.0:
            executed = executed + rng.normal(0.0, action_noise_std, np.shape(executed))
        obs, *_ = env.step(np.clip(np.asarray(executed, np.float32), -1.0, 1.0))
    return Episode(np.asarray(observations, np.float32), np.asarray(labels, np.float32))


def dagger(task: str, make_expert: Callable[..., Any], *, config: DAggerConfig = DAggerConfig(),
           policy_config: PolicyConfig = PolicyConfig(), log: Callable[[str], None] | None = None
           ) -> tuple[PolicyParams, list[dict[str, float]]]:
    """The DAgger loop of the module docstring in ``task``'s reference env.

    Args:
      make_expert: the expert's class, ``make_expert(env, config, rng=...)`` with MPPI's ``act()`` (the
        interface of ``mppi.plan_episode``; ``mjx_irl.scripted.CONTROLLERS``).

    Returns:
      the final policy and one record per fitted policy (rounds + 1): round, pairs, bc_loss, and the
      mean-action success rate on ``evaluation_episodes`` reference episodes (``evaluate.evaluate_reference``).
    """
    from mjx_irl.envs import env_class
    from mjx_irl.envs.reference import make_reference
    from mjx_irl.evaluate import evaluate_reference
    from mjx_irl.mppi import plan_episode

    horizon = env_class(task).episode_length
    expert_episodes = [plan_episode(task, seed, horizon, controller=make_expert)
                       for seed in range(config.initial_episodes)]
    observations = [e["observations"] for e in expert_episodes]
    actions = [e["actions"] for e in expert_episodes]
    key = jax.random.key(config.seed)
    init_key, key = jax.random.split(key)
    initial = init_policy(policy_config, init_key, observations[0].shape[1], actions[0].shape[1])
    rng = np.random.default_rng(config.seed)
    env = make_reference(task)
    policy_mean = jax.jit(mean_action)  # compiled once: each round's params are an argument, not a new closure
    history, start = [], time.perf_counter()
    for k in range(config.rounds + 1):
        key, bc_key = jax.random.split(key)
        params, bc_metrics = behavior_cloning(BCConfig(epochs=config.bc_epochs), initial,
                                              np.concatenate(observations), np.concatenate(actions), bc_key)
        success = (evaluate_reference(task, params, config.evaluation_episodes, config.evaluation_seed)["success_rate"]
                   if config.evaluation_episodes else float("nan"))
        history.append({"round": k, "pairs": int(sum(len(o) for o in observations)),
                        "bc_loss": float(bc_metrics["bc_loss_after"]), "success_rate": success,
                        "seconds": round(time.perf_counter() - start, 1)})
        if log is not None:
            log(f"round {k}/{config.rounds}: {history[-1]['pairs']} pairs, BC loss {history[-1]['bc_loss']:.4f}, "
                f"success {success:.2f} ({config.evaluation_episodes} episodes), {history[-1]['seconds']:.0f} s")
        if k == config.rounds:
            return params, history
        learner = lambda obs, p=params: np.asarray(policy_mean(p, jnp.asarray(obs, jnp.float32)))  # noqa: E731
        share = config.beta_decay ** (k + 1)
        for i in range(config.episodes_per_round):
            episode = labelled_episode(env, make_expert, learner, share, 10000 + 1000 * k + i, horizon, rng,
                                       config.action_noise_std)
            observations.append(episode.observations)
            actions.append(episode.expert_actions)
    raise AssertionError("unreachable")
