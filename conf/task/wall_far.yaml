# Around a floating wall in the middle of the room, visual range 3 (thesis 4.4.4).
name: WallFar
id: octree/WallFar-v0
max_episode_steps: 200
eval_episodes: 1
kwargs: {}
