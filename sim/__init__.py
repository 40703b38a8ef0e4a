"""Simulated sparse 3-D LIDAR scans of walls, boxes and legs (ground truth included).

Quick use::

    from sim import simulate
    s = simulate("box-wall", seed=0)          # SimScan, robot frame
    s.points, s.labels, s.faces, s.truth      # (N,3), (N,), (N,), list of dicts
    s.save("scan.npz"); SimScan.load("scan.npz")

See :mod:`sim.scene` (objects, frames, faces, goal poses), :mod:`sim.layouts` (named, random and room
scenes, decoys) and
:mod:`sim.lidar` (sensor model, :func:`scan`).
"""

from sim.layouts import SCENE_NAMES, footprint_overlap, make_scene, random_scene, room_scene
from sim.lidar import (
    DEFAULT_POSE,
    LABEL_FLOOR,
    LABEL_SPURIOUS,
    LidarConfig,
    SimScan,
    beam_directions,
    scan,
    simulate,
    visible_surfaces,
)
from sim.scene import (
    DEFAULT_SENSOR_HEIGHT,
    Box,
    Leg,
    Scene,
    Wall,
    dock_face_index,
    goal_pose,
    object_faces,
    pose_robot_to_world,
    pose_world_to_robot,
    robot_to_world,
    world_to_robot,
    wrap_angle,
    wrap_axis,
)

__all__ = [
    "DEFAULT_POSE",
    "DEFAULT_SENSOR_HEIGHT",
    "LABEL_FLOOR",
    "LABEL_SPURIOUS",
    "SCENE_NAMES",
    "Box",
    "LidarConfig",
    "Leg",
    "Scene",
    "SimScan",
    "Wall",
    "beam_directions",
    "dock_face_index",
    "footprint_overlap",
    "goal_pose",
    "make_scene",
    "object_faces",
    "pose_robot_to_world",
    "pose_world_to_robot",
    "random_scene",
    "room_scene",
    "robot_to_world",
    "scan",
    "simulate",
    "visible_surfaces",
    "world_to_robot",
    "wrap_angle",
    "wrap_axis",
]
