# TD3 (twin critics, delayed actor, target smoothing) with the thesis's HER protocol.
defaults:
  - her_ddpg
name: her_td3
algo: td3
policy_delay: 2
target_policy_noise: 0.2
target_noise_clip: 0.5
