"""Robot descriptions: one tree per robot, written as URDF (Pinocchio/PlaCo) and MJCF (MuJoCo).

``python -m legs_f2f.models.build`` regenerates ``robots/go2_saber/`` and ``robots/ur5e/``.
"""

from legs_f2f.models.description import Body, DescriptionError, Frame, Geom, Inertial, Joint, Robot

__all__ = ["Body", "DescriptionError", "Frame", "Geom", "Inertial", "Joint", "Robot"]
