"""Collision bitmasks shared by the scene's entities.

MuJoCo lets two geoms collide when (contype_a & conaffinity_b) or (contype_b &
conaffinity_a). The ground and the robot use bit 1. The obstacle uses bit 2 only,
so it never touches the ground (it is kinematic and stands on it), while robot and
ball, whose conaffinity carries bit 2 as well, still collide with it.
"""

GROUND_BIT = 1
OBSTACLE_BIT = 2
DYNAMIC_CONAFFINITY = GROUND_BIT | OBSTACLE_BIT
"""conaffinity of the robot's and the ball's geoms."""
