"""Named run sizes for ``python -m mjx_irl.run --preset``: how many trajectories, iterations and checkpoints.

A preset only sets how big a run is; the method's own hyperparameters keep the defaults cited in
``train.TrainConfig`` and ``irl.IRLConfig``. Flags given on the command line (``--iterations``,
``--num-envs``, ``--checkpoint-every``) override the preset's values.

* ``paper``: the sizes of the paper's experiments (200 trajectories per iteration).
* ``gpu``: larger batches for one big accelerator (more trajectories per iteration, same iterations).
* ``cpu-smoke``: a run that finishes on 2 CPU cores within 10 minutes (MJX compilation included), to
  check that everything works end to end; its numbers mean nothing.

Sources cited below:
  [Orbik code] github.com/Jendker/inverse_rl_dexterous_hand, ``configs/default.yaml`` and
    ``configs/config/IRL.yaml``; its training loop is github.com/Jendker/mjrl ``mjrl/utils/train_agent.py``.
  [findings] ../shared/notes/mjx-adroit-findings.md (MJX throughput measured on one H100).

An iteration here is one policy (NPG) update on one batch of trajectories. The authors' IRL "steps" are
outer iterations: outer iteration i runs n(i) = int(1 + 3 i / 150) policy updates (capped at 4,
``calculate_policy_update_count``), then one discriminator fit. Their 200 steps are thus 50 x (1 + 2 + 3 + 4)
= 500 policy updates and 200 fits, which is what 500 iterations here run (``irl.fit.policy_updates_per_fit``
counts fits the same way).
"""

from __future__ import annotations

import dataclasses

from mjx_irl.irl.config import METHODS as IRL_METHODS


@dataclasses.dataclass(frozen=True)
class Preset:
    """Overrides of the run size.

    Attributes:
      name: the ``--preset`` value.
      num_trajectories: episodes collected per iteration (one per parallel env).
      irl_iterations: training iterations of the IRL methods (ours, ours-no-noise, airl, gail).
      rl_iterations: training iterations of the forward-RL methods (dapg, npg).
      evaluation_episodes: mean-action episodes per iteration beside the sampled ones (``--eval-episodes``).
      checkpoint_every: iterations between checkpoints (one is also written at the end).
    """

    name: str
    num_trajectories: int
    irl_iterations: int
    rl_iterations: int
    checkpoint_every: int
    evaluation_episodes: int

    def iterations(self, method: str) -> int:
        """The preset's iteration count for ``method``."""
        return self.irl_iterations if method in IRL_METHODS else self.rl_iterations


PAPER = Preset(
    name="paper",
    num_trajectories=200,  # [Orbik code] default.yaml train.num_traj: 200 (as the DAPG paper)
    irl_iterations=500,  # [Orbik code] IRL.yaml train.steps: 200 outer iterations = 500 policy updates (above)
    rl_iterations=100,  # [Orbik code] default.yaml train.steps: 100 (hand_dapg dapg.txt rl_num_iter)
    checkpoint_every=15,  # [Orbik code] default.yaml train.save_freq: 15
    # hand_dapg dapg/examples/dapg.txt eval_rollouts: 25 (mean actions, every iteration), rounded up to a
    # multiple of 8 so that the batch of 200 + 32 splits over 2, 4 or 8 GPUs (--devices) as 200 does
    evaluation_episodes=32,
)

GPU = Preset(
    name="gpu",
    # [findings] MJX env throughput on one H100 grows up to a batch of ~4096 envs (90K steps/s) and then
    # flattens (98.7K at 8192); the whole training step at this size is not measured yet.
    num_trajectories=4096,
    irl_iterations=500,  # as PAPER: [Orbik code] IRL.yaml train.steps, 200 outer = 500 policy updates
    rl_iterations=100,  # as PAPER: [Orbik code] default.yaml train.steps
    checkpoint_every=15,  # as PAPER: [Orbik code] default.yaml train.save_freq
    evaluation_episodes=32,  # as PAPER: hand_dapg dapg.txt eval_rollouts, rounded up to a multiple of 8
)

CPU_SMOKE = Preset(
    name="cpu-smoke",
    # ours: measured on 2 shared CPU cores (2026-12-13): the whole default run (python -m mjx_irl.run --task door
    # --demos <human door demos>, compilation from cold included) took 2 min 18 s; compiling the step alone
    # took 100-115 s and an iteration with 2 envs 4-11 s, depending on the other load on the machine.
    num_trajectories=4,
    irl_iterations=10,  # ours: see num_trajectories
    rl_iterations=10,  # ours: see num_trajectories
    checkpoint_every=5,  # ours: exercises a mid-run checkpoint and the final one
    evaluation_episodes=0,  # ours: 32 would add 8x the sampled envs' simulation to every iteration
)

PRESETS: dict[str, Preset] = {preset.name: preset for preset in (PAPER, GPU, CPU_SMOKE)}


def default_preset_name(backend: str) -> str:
    """``paper`` on a GPU, else ``cpu-smoke`` (a paper-sized run would take days on a CPU)."""
    return PAPER.name if backend == "gpu" else CPU_SMOKE.name
