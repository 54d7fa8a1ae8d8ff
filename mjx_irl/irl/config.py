"""Configuration of the reward-learning (IRL) side of training.

``IRLConfig`` holds everything static: the method, network sizes, batch sizes, buffer sizes. The two
hyperparameters that a sweep may ``vmap`` over (the reward-normalisation step beta and the noise-sample
ratio omega) are read from it by ``IRLHyperparams.from_config`` into a pytree of arrays, and every stage
takes that pytree, so nothing takes its shape from them.

Sources cited below:
  [Orbik] Orbik, Agostini, Lee, "Inverse reinforcement learning for dexterous hand manipulation" (ICDL 2021).
  [Orbik code] the authors' released code, github.com/Jendker/inverse_rl_dexterous_hand
    (``configs/config/IRL.yaml``, ``training/helper_functions.py``, ``inverse_rl/models/airl_state.py``,
    ``inverse_rl/noise_samples_generator.py``, ``inverse_rl/models/imitation_learning.py``).
  [AIRL] Fu, Luo, Levine, "Learning robust rewards with adversarial inverse RL" (ICLR 2018).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

Method = Literal["ours", "ours-no-noise", "airl", "gail"]
RewardForm = Literal["state_only", "state_action"]
NoiseVariant = Literal["policy_history", "expert_and_policy"]
NoiseActions = Literal["policy_path", "gaussian"]

METHODS: tuple[str, ...] = ("ours", "ours-no-noise", "airl", "gail")


@dataclasses.dataclass(frozen=True)
class IRLConfig:
    """Static configuration of the discriminator, its fit, the noise samples and the reward normaliser.

    ``method`` names the variant; build the non-default ones with ``IRLConfig.for_method`` so that the
    switches below agree with it (``__post_init__`` rejects contradictions):
      * ``"ours"``: AIRL + reward-input masking + noise samples [Orbik].
      * ``"ours-no-noise"``: AIRL + masking, no noise samples [Orbik, Table 1].
      * ``"airl"``: plain AIRL on the full observation [AIRL].
      * ``"gail"``: GAIL discriminator on (s, a), no noise samples; full observation unless
        ``use_feature_mask`` is overridden to True.
    """

    method: Method = "ours"  # [Orbik]: the full method
    # AIRL's f: "state_only" g(s) + gamma_d h(s') - h(s), or "state_action" f(s, a). Ignored by "gail".
    reward_form: RewardForm = "state_only"  # [Orbik code] IRL.yaml discr.state_only: true
    use_feature_mask: bool = True  # [Orbik] reward input masking; [Orbik code] helper_functions visible_indices
    # Whether the mask applies to AIRL's shaping potential h too. [Orbik code] airl_state.py Discriminator masks
    # only the reward g (rew_input) and feeds h (fitted_value_fn) the whole observation; True is this project's
    # form before 2026-12-21 (both masked).
    mask_shaping: bool = False
    noise_sample_ratio: float = 0.2  # [Orbik] omega = 0.2; [Orbik code] samples_percent: 20
    # Static upper bound on omega: sizes the noise-sample arrays so omega can be a traced array below it.
    max_noise_sample_ratio: float = 0.5  # ours: a buffer bound, not a method parameter
    noise_variant: NoiseVariant = "policy_history"  # [Orbik code] noise_samples_generator.py (see noise.py)
    noise_history_iterations: int = 10  # [Orbik code] noise_samples_generator.py keeps values[-10:]
    noise_std_coefficient: float = 1.0  # [Orbik code] helper_functions: std_dev_coefficient = 1
    # The noise samples' actions and log pi: "policy_path" copies one policy path's actions and its log pi(a_t|s_t)
    # into each noise trajectory; "gaussian" draws them from the Gaussian of the policy's actions, log pi at the
    # noise state (this project's first form; those log-probs sit ~10 nats below the policy's own on hammer,
    # which makes the noise samples look expert to AIRL's logit f - log pi: RESULTS.md, IRL on CPU MuJoCo).
    noise_actions: NoiseActions = "policy_path"  # [Orbik code] noise_samples_generator.py (see noise.py)
    # beta of [Orbik] Eq. 7; 0 = off. The released "our method" runs (README Fig. 5) leave it at 0;
    # Table 2 sweeps it (README example 0.001).
    reward_norm_step: float = 0.0  # [Orbik code] IRL.yaml normalization_lr: 0
    reward_norm_min_variance: float = 1e-8  # ours: guard for sigma^2 = nu - mu^2 going tiny or negative
    discriminator_lr: float = 1e-3  # [Orbik code] IRL.yaml discr.lr: 1e-3 (Adam)
    policy_minibatch_size: int = 256  # [Orbik code] IRL.yaml discr.batch_size: 256 (generator side)
    expert_minibatch_size: int = 256  # [Orbik code] IRL.yaml discr.batch_size: 256 (expert side)
    minibatches_per_fit: int = 30  # [Orbik code] IRL.yaml max_itrs: 30
    # [Orbik]: stop a fit once the discriminator loss is below 0.01. [Orbik code] stops at 3.5 (airl_state.py
    # AIRL.fit minimal_loss=3.5; irl.py fit_irl passes none): run.py --discriminator-loss-threshold 3.5.
    loss_threshold: float = 0.01
    min_policy_updates: int = 1  # [Orbik code] helper_functions irl_kwargs min_updates=1
    max_policy_updates: int = 4  # [Orbik code] IRL.yaml max_gen_updates: 4
    policy_update_ramp_iterations: int = 150  # [Orbik code] IRL.yaml steps_till_max_gen_updates: 150
    discriminator_discount: float = 1.0  # [Orbik code] airl_state.py Discriminator(discount=1.0)
    reward_hidden_sizes: tuple[int, ...] = (64, 64)  # [Orbik code] IRL.yaml arch_args d_hidden 64, 2 layers
    shaping_hidden_sizes: tuple[int, ...] = (48, 48)  # [Orbik code] airl_state.py value fn d_hidden=48
    state_action_hidden_sizes: tuple[int, ...] = (63, 63)  # [Orbik]: f(s, a) with 2 x 63 ReLU
    gail_hidden_sizes: tuple[int, ...] = (32, 32)  # [Orbik code] imitation_learning.GAIL: relu_net 2 x 32

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.reward_form not in ("state_only", "state_action"):
            raise ValueError(f"unknown reward_form {self.reward_form!r}")
        if self.noise_variant not in ("policy_history", "expert_and_policy"):
            raise ValueError(f"unknown noise_variant {self.noise_variant!r}")
        if self.noise_actions not in ("policy_path", "gaussian"):
            raise ValueError(f"unknown noise_actions {self.noise_actions!r}")
        if not 0.0 <= self.noise_sample_ratio <= self.max_noise_sample_ratio < 1.0:
            raise ValueError("need 0 <= noise_sample_ratio <= max_noise_sample_ratio < 1")
        if self.method in ("ours-no-noise", "airl", "gail") and self.noise_sample_ratio != 0.0:
            raise ValueError(f"method {self.method!r} uses no noise samples; build it with IRLConfig.for_method")
        if self.method == "airl" and self.use_feature_mask:
            raise ValueError("plain AIRL sees the full observation (AIRL + mask is 'ours-no-noise'); "
                             "build it with IRLConfig.for_method")
        if self.noise_history_iterations < 1 or self.minibatches_per_fit < 1:
            raise ValueError("noise_history_iterations and minibatches_per_fit must be >= 1")
        if not 1 <= self.min_policy_updates <= self.max_policy_updates or self.policy_update_ramp_iterations < 1:
            raise ValueError("need 1 <= min_policy_updates <= max_policy_updates and a positive ramp length")

    @classmethod
    def for_method(cls, method: Method, **overrides) -> "IRLConfig":
        """The config of a named method, with the switches it implies; ``overrides`` replace any field."""
        implied = {
            "ours": {},
            "ours-no-noise": {"noise_sample_ratio": 0.0},
            "airl": {"noise_sample_ratio": 0.0, "use_feature_mask": False},
            "gail": {"noise_sample_ratio": 0.0, "use_feature_mask": False},
        }
        if method not in implied:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        return cls(**{"method": method, **implied[method], **overrides})

    @property
    def discriminator_kind(self) -> str:
        """``"airl_state_only"``, ``"airl_state_action"`` or ``"gail"``."""
        return "gail" if self.method == "gail" else f"airl_{self.reward_form}"

    @property
    def uses_noise_samples(self) -> bool:
        """Whether the noise-sample stage runs at all (omega itself may still be a traced 0)."""
        return self.method == "ours"


@struct.dataclass
class IRLHyperparams:
    """The hyperparameters a sweep may trace (``vmap`` over them); every leaf is a () float32 array.

    Attributes:
      reward_norm_step: beta of the EMA reward normaliser ([Orbik] Eq. 7); 0 turns normalisation off.
      noise_sample_ratio: omega, the fraction of all generator samples that are noise samples; must not
        exceed ``IRLConfig.max_noise_sample_ratio`` (the count is clipped to that static bound).
    """

    reward_norm_step: jax.Array
    noise_sample_ratio: jax.Array

    @classmethod
    def from_config(cls, config: IRLConfig) -> "IRLHyperparams":
        return cls(
            reward_norm_step=jnp.asarray(config.reward_norm_step, jnp.float32),
            noise_sample_ratio=jnp.asarray(config.noise_sample_ratio, jnp.float32),
        )
