"""Reward learning: AIRL / GAIL discriminators with the fixes of Orbik et al. (2021).

Modules: ``config`` (IRLConfig, IRLHyperparams), ``masks`` (reward-input masking), ``discriminator``
(logits, loss, reward), ``noise`` (noise samples and their ring buffer), ``normalization`` (EMA reward
normaliser), ``fit`` (discriminator fit, policy-update ramp), ``state`` (IRLState, update_irl,
learned_reward).
"""

from mjx_irl.irl.config import IRLConfig, IRLHyperparams
from mjx_irl.irl.discriminator import (
    DiscriminatorSpec,
    Transitions,
    concatenate_transitions,
    demo_steps,
    discriminator_logits,
    discriminator_loss,
    init_discriminator_params,
    make_discriminator,
    make_transitions,
    unnormalized_reward,
    with_log_prob,
)
from mjx_irl.irl.fit import FitMetrics, fit_discriminator, make_discriminator_optimizer, policy_updates_per_fit
from mjx_irl.irl.masks import reward_feature_indices, select_reward_features
from mjx_irl.irl.noise import (
    NoiseBuffer,
    copy_policy_path_actions,
    fit_noise_gaussian,
    init_noise_buffer,
    max_noise_samples,
    num_noise_samples,
    sample_noise_transitions,
    update_noise_buffer,
)
from mjx_irl.irl.normalization import (
    RewardNormState,
    init_reward_normalizer,
    normalize_reward,
    update_reward_normalizer,
)
from mjx_irl.irl.state import IRLState, init_irl_state, learned_reward, update_irl
