# geb079.bt with start and goal drawn in free known space, >= 5 m apart along a free path.
name: OfficeRandomized
id: octree/OfficeRandomized-v0
max_episode_steps: 1000
eval_episodes: 100
kwargs: {}
