# A generated building (envs/generated.py): rooms of drawn sizes joined by doorways, boxes and
# pillars, start and goal drawn in its free space at least 3 m apart. task.kwargs.map.seed=N
# picks the building (any key of envs.generated.make_building the same way): train on some
# seeds and evaluate zero-shot on others (python -m octosweep.evaluate ... task=building
# task.kwargs.map.seed=N), ideally with observation_type=raycast goal_frame=relative.
name: Building
id: octree/Building-v0
max_episode_steps: 200
eval_episodes: 20
kwargs:
  map:
    type: building
    seed: 0
  start_range: auto
  goal_range: auto
  min_distance: 3.0
  # A list of seeds (task.kwargs.map.seed=[0,1,2,3]) puts those buildings side by side: each
  # episode starts in one of them, drawn by free volume, and its goal lies in the same one.
  components: all
