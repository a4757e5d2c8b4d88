# @package _global_
# The reference of the buildings ablation (conf/experiment/buildings_ablation.yaml): its
# settings as they are.
