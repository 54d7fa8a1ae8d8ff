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

The returned policy is a 2 x 32 tanh Gaussian MLP like DAPG's, so its own successful rollouts (``python -m
mjx_irl.demos generate --policy``) are demonstrations a DAPG policy can clone, by construction.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_irl.rl.bc import BCConfig, behavior_cloning
from mjx_irl.rl.policy import PolicyConfig, PolicyParams, init_policy, mean_action


@dataclasses.dataclass(frozen=True)
class DAggerConfig:
    """Defaults: relocate's, from the scripted controller's distillation on 2026-12-17 (RESULTS.md)."""

    initial_episodes: int = 25  # the expert's own episodes in D_0 (reset seeds 0 ..), as many as DAPG's demos
    rounds: int = 12  # aggregation rounds (6 reached 75 % success in the reference env, 12 more: RESULTS.md)
    episodes_per_round: int = 20  # learner episodes labelled per round
    beta_decay: float = 0.5  # the expert's share of executed actions in round k: beta_decay ** (k + 1)
    bc_epochs: int = 60  # behaviour cloning epochs per round (the DAPG warm start uses 5 on 25 episodes)
    evaluation_episodes: int = 20  # mean-action episodes of each round's policy in the reference env
    seed: int = 0  # initial weights, minibatches, expert-or-learner draws; reset seeds are 10000 + 1000 k + i
    evaluation_seed: int = 500  # evaluation episodes reset from evaluation_seed + i (not the training resets)


@dataclasses.dataclass
class Episode:
    """One reference-env episode: observations (T, obs_dim) before each step, the expert's actions there
    (T, act_dim), and goal flags (T,) after each step."""

    observations: np.ndarray
    expert_actions: np.ndarray
    goal_achieved: np.ndarray


def labelled_episode(env, make_expert: Callable[[Any], Any], learner: Callable[[np.ndarray], np.ndarray] | None,
                     expert_share: float, reset_seed: int, horizon: int, rng: np.random.Generator) -> Episode:
    """An episode from ``env.reset(seed=reset_seed)`` that executes the expert's action with probability
    ``expert_share`` and ``learner(obs)`` otherwise (``learner`` None: the expert's always), labelling every
    state with the expert's action. ``make_expert(env).act()`` gives the expert's action (A,) for the env's
    current state."""
    obs, _ = env.reset(seed=reset_seed)
    expert = make_expert(env)
    observations, labels, goals = [], [], []
    for _ in range(horizon):
        # float32, clipped: the actions plan_episode executes and the demonstration files store
        label = np.clip(expert.act(), -1.0, 1.0).astype(np.float32)
        observations.append(obs)
        labels.append(label)
        executed = label if learner is None or rng.random() < expert_share else learner(obs)
        obs, _, _, _, info = env.step(np.clip(np.asarray(executed, np.float32), -1.0, 1.0))
        goals.append(bool(info["success"]))
    return Episode(np.asarray(observations, np.float32), np.asarray(labels, np.float32), np.asarray(goals))


def dagger(env, make_expert: Callable[[Any], Any], *, horizon: int, min_goal_steps: int,
           config: DAggerConfig = DAggerConfig(),
           policy_config: PolicyConfig = PolicyConfig(), log: Callable[[str], None] | None = None
           ) -> tuple[PolicyParams, list[dict[str, float]]]:
    """The DAgger loop of the module docstring in the reference env ``env``.

    Args:
      make_expert: ``make_expert(env).act()`` is the expert's action (A,) for the env's current state.
      horizon: episode length; min_goal_steps: success is goal on more than this many steps (mj_envs rule).

    Returns:
      the final policy and one record per fitted policy (rounds + 1): round, pairs, bc_loss, and the
      mean-action success rate on ``evaluation_episodes`` reference episodes.
    """
    rng = np.random.default_rng(config.seed)
    expert_episodes = [labelled_episode(env, make_expert, None, 1.0, i, horizon, rng)
                       for i in range(config.initial_episodes)]
    observations = [e.observations for e in expert_episodes]
    actions = [e.expert_actions for e in expert_episodes]
    key = jax.random.key(config.seed)
    init_key, key = jax.random.split(key)
    initial = init_policy(policy_config, init_key, observations[0].shape[1], actions[0].shape[1])
    history, start = [], time.perf_counter()
    for k in range(config.rounds + 1):
        key, bc_key = jax.random.split(key)
        params, bc_metrics = behavior_cloning(BCConfig(epochs=config.bc_epochs), initial,
                                              np.concatenate(observations), np.concatenate(actions), bc_key)
        act = jax.jit(lambda o, p=params: mean_action(p, o))
        learner = lambda obs: np.asarray(act(jnp.asarray(obs, jnp.float32)))  # noqa: E731
        evaluations = [labelled_episode(env, make_expert, learner, 0.0, config.evaluation_seed + i, horizon, rng)
                       for i in range(config.evaluation_episodes)]
        success = float(np.mean([e.goal_achieved.sum() > min_goal_steps for e in evaluations]))
        history.append({"round": k, "pairs": int(sum(len(o) for o in observations)),
                        "bc_loss": float(bc_metrics["bc_loss_after"]), "success_rate": success,
                        "seconds": round(time.perf_counter() - start, 1)})
        if log is not None:
            log(f"round {k}/{config.rounds}: {history[-1]['pairs']} pairs, BC loss {history[-1]['bc_loss']:.4f}, "
                f"success {success:.2f} ({config.evaluation_episodes} episodes), {history[-1]['seconds']:.0f} s")
        if k == config.rounds:
            return params, history
        share = config.beta_decay ** (k + 1)
        for i in range(config.episodes_per_round):
            episode = labelled_episode(env, make_expert, learner, share, 10000 + 1000 * k + i, horizon, rng)
            observations.append(episode.observations)
            actions.append(episode.expert_actions)
    raise AssertionError("unreachable")
