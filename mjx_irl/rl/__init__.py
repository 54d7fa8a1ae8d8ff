"""Policy optimisation: Gaussian MLP policy, value baseline, GAE, NPG/DAPG, behaviour cloning, rollouts."""
