# Any map of your own: task.kwargs.map=/path/to/scan.bt (or .ot); ranges "auto" draw free,
# connected start/goal pairs for you, or give [[x,y,z],[x,y,z]] boxes.
name: Map
id: octree/Map-v0
max_episode_steps: 1000
eval_episodes: 100
kwargs:
  map: ???
  start_range: auto
  goal_range: auto
