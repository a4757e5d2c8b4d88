"""Octree navigation environments (thesis chapter 3) on real OctoMap trees.

``import envs`` registers the tasks in gymnasium's namespace ``octree``.
"""

from envs.maps import load_tree, make_room, resolve_map, tree_from_point_clouds
from envs.octree_env import OctreeEnv
from envs.pointcloud import read_point_cloud
from envs.tasks import TASK_IDS, register_tasks
from envs.vector_env import OctreeVectorEnv

register_tasks()

__all__ = ["OctreeEnv", "OctreeVectorEnv", "TASK_IDS", "load_tree", "make_room", "read_point_cloud",
           "resolve_map", "tree_from_point_clouds"]
