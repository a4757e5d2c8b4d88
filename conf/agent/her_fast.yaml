# her_ddpg with 3 x 128 networks instead of 3 x 256: the best of the solve_fast search
# (conf/search/solve_fast.yaml; 12 trials on WallFar and Office, seeds 1000-1002, study in
# multirun/solve_fast). Its trial 7 solved WallFar on 3 of 3 seeds in 76-85 CPU seconds,
# where her_ddpg takes about 160; 3 x 64 and 2 x 64 solved it on 0 and 1 of 3. None of the
# 12 trials solved Office within the search's 90 CPU seconds. The side-by-side measurement
# on fresh seeds is docs/results/time_to_solve.
# Tried on top of it, one change at a time, and not kept (docs/results/her_fast_tuning):
# learning rates 2e-3 with 80 batches a cycle solved WallFar in 20 % fewer updates on seeds
# 1000-1001, yet in more on fresh seeds 0-1 and on Office; 80 batches alone, batch 128 or
# 512, gamma 0.98 and a target update every gradient step were no faster.
defaults:
  - her_ddpg
name: her_fast
hidden_size: 128
