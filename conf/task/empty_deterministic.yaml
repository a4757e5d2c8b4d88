# 15 m across an empty 20 x 10 x 10 m room, fixed start and goal (thesis 4.4.2).
name: EmptyDeterministic
id: octree/EmptyDeterministic-v0
max_episode_steps: 200
eval_episodes: 1
kwargs: {}
