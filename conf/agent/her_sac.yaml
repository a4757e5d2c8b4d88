# SAC (stochastic actor, automatic entropy tuning) with the thesis's HER protocol. Its own
# exploration replaces random_eps and noise_eps.
defaults:
  - her_ddpg
name: her_sac
algo: sac
random_eps: 0.0
noise_eps: 0.0
