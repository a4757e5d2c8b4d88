# The thesis's agent: DDPG + HER with OpenAI baselines' HER defaults (SPEC section 6).
name: her_ddpg
algo: ddpg
actor_lr: 1e-3
critic_lr: 1e-3
buffer_size: 1000000
polyak: 0.95
action_l2: 1.0
random_eps: 0.3
noise_eps: 0.2
replay_k: 4
hidden_size: 256
n_hidden: 3
gamma: null   # 1 - 1/T
