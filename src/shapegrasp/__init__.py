"""shapegrasp: grasp synthesis from point clouds by rigid shape matching.

Conventions (see docs/FRAMES.md): metres; poses ``(x, y, z, qw, qx, qy, qz)`` with scalar-first
unit quaternions; gripper frame with its origin at the flange, +z approach, +y closing; SDFs
negative inside.
"""

__version__ = "0.1.0"
