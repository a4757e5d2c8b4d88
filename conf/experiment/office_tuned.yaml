# @package _global_
# Office-v0 in the absolute frame with trial 3 of `make tune SEARCH=office`, at the
# two_hours budget, on seeds 1-5 (the search's trials all ran seed 0):
#   python -m octosweep -m +experiment=office_tuned
# Evidence (it learns Office no better than her_ddpg's defaults): docs/results/office_tuned/NOTES.md
# and docs/results/office_tuned/README.md.
defaults:
  - override /budget: two_hours
  - override /task: office
  - override /hydra/launcher: local

name: office_tuned
goal_frame: absolute
agent:
  gamma: 0.9220447715305835          # her_ddpg: 1 - 1/T = 0.999
  actor_lr: 0.0012021363959453036    # 1e-3
  critic_lr: 0.0007037439887397327   # 1e-3
  action_l2: 0.0429061957961596      # 1.0
  polyak: 0.9848081856510331         # 0.95
  replay_k: 7                        # 4
  random_eps: 0.26117799569290934    # 0.3
  noise_eps: 0.14882297805872194     # 0.2

hydra:
  sweeper:
    params:
      seed: 1,2,3,4,5
