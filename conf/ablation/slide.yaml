# @package _global_
# A blocked move slides along the face it hits instead of staying (docs/environments.md, Collisions).
collision: slide
