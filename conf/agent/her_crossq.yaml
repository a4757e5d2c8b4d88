# CrossQ (sb3-contrib: SAC without target networks, its critics batch-renormalised and fed
# the current and next states in one batch) with the thesis's HER protocol. Its own
# settings (n_critics, batch_norm_momentum, renorm_warmup_steps) take the schema's defaults
# (octosweep/config.py, `AgentConfig`), which are sb3-contrib's, and policy_delay is
# CrossQ's 3. Without target networks, polyak and target_update change nothing. Its own
# exploration replaces random_eps and noise_eps, as her_sac's does. Its networks are
# her_ddpg's 3 x 256, not CrossQ's wider critics (agent.hidden_size sets both).
defaults:
  - her_ddpg
name: her_crossq
algo: crossq
random_eps: 0.0
noise_eps: 0.0
policy_delay: 3
