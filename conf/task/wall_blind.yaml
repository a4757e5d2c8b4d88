# Around a floating wall in the middle of the room, visual range 0 (thesis 4.4.4).
name: WallBlind
id: octree/WallBlind-v0
max_episode_steps: 200
eval_episodes: 1
kwargs: {}
