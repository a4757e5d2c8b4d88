# TQC (sb3-contrib: SAC's stochastic actor and entropy tuning, critics of quantiles whose
# target drops the top ones) with the thesis's HER protocol. Its own settings (n_quantiles,
# top_quantiles_to_drop_per_net, n_critics) take the schema's defaults (octosweep/config.py,
# `AgentConfig`), which are sb3-contrib's. Its own exploration replaces random_eps and
# noise_eps, as her_sac's does.
defaults:
  - her_ddpg
name: her_tqc
algo: tqc
random_eps: 0.0
noise_eps: 0.0
