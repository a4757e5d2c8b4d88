# The same room, start and goal drawn from boxes at either end (thesis 4.4.3).
name: EmptyRandomized
id: octree/EmptyRandomized-v0
max_episode_steps: 200
eval_episodes: 100
kwargs: {}
