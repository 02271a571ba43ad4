"""Camera poses in numpy: pose files (``files``: KITTI, TUM, a scene's ``poses.txt``), SE(3) helpers
(``se3``) and relative poses chained into trajectories (``trajectory``). The file readers and writers
and the SE(3) helpers are importable from here."""

from mgdepth.poses.files import (
    MAX_TRANSLATION,
    QUATERNION_NORM_TOLERANCE,
    ROTATION_TOLERANCE,
    Trajectory,
    check_rotations,
    check_translations,
    detect_format,
    format_kitti_poses,
    format_tum_trajectory,
    read_kitti_poses,
    read_kitti_times,
    read_poses,
    read_trajectory,
    read_tum_trajectory,
    write_kitti_poses,
    write_tum_trajectory,
)  # fmt: skip
from mgdepth.poses.se3 import average_rigid, matrix_to_quaternion, quaternion_to_matrix, rigid_inverse

__all__ = [
    "MAX_TRANSLATION", "QUATERNION_NORM_TOLERANCE", "ROTATION_TOLERANCE", "Trajectory", "average_rigid",
    "check_rotations", "check_translations", "detect_format", "format_kitti_poses", "format_tum_trajectory",
    "matrix_to_quaternion", "quaternion_to_matrix", "read_kitti_poses", "read_kitti_times", "read_poses",
    "read_trajectory", "read_tum_trajectory", "rigid_inverse", "write_kitti_poses", "write_tum_trajectory",
]  # fmt: skip
