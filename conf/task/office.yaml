# From the FR-079 corridor into a room off it (geb079.bt at depth 14, 0.32 m voxels).
name: Office
id: octree/Office-v0
max_episode_steps: 1000
eval_episodes: 1
kwargs: {}
