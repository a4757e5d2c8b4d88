# One step-pair towards a random goal in an empty 5 m box (thesis 4.4.1). The four thesis
# variants are reward_type x observation_type.
name: RandomDirection
id: octree/RandomDirectionSparseContinuous-v0
max_episode_steps: 2
eval_episodes: 100
kwargs: {}
