"""Dynamic manipulation scenes, registered by name.

>>> scene = make_scene("carrot_handover", robot="gripper")
>>> scene.reset(seed=0)

Each scene is a :class:`~legs_f2f.scenes.base.Scene` subclass (one file per scene) with its
own config class; ``robot`` defaults to the scene's own robot (``Scene.robots[0]``).
"""

from __future__ import annotations

from legs_f2f.scenes.base import FAILURES, Evaluation, Scene, SceneConfig, SceneConfigError
from legs_f2f.scenes.carrot_handover import CarrotHandover
from legs_f2f.scenes.hammer_handover import HammerHandover
from legs_f2f.scenes.moving_banana import MovingBanana
from legs_f2f.scenes.pullback_car import PullbackCar
from legs_f2f.scenes.rolling_bottle import RollingBottle
from legs_f2f.scenes.tape_measure_hold import TapeMeasureHold

SCENES: dict[str, type[Scene]] = {
    cls.name: cls
    for cls in (
        CarrotHandover,
        TapeMeasureHold,
        HammerHandover,
        PullbackCar,
        MovingBanana,
        RollingBottle,
    )
}


def make_scene(name: str, robot: str | None = None, config: SceneConfig | None = None) -> Scene:
    """Build the scene ``name`` for ``robot`` (default: the scene's own robot).

    Raises:
        SceneConfigError: for an unknown scene (the message lists the valid ones), a robot the
            scene does not support (listing those it does) or a config of the wrong type.
    """
    if name not in SCENES:
        raise SceneConfigError(f"unknown scene {name!r}; valid scenes: {', '.join(SCENES)}")
    return SCENES[name](robot=robot, config=config)


__all__ = [
    "FAILURES",
    "SCENES",
    "Evaluation",
    "Scene",
    "SceneConfig",
    "SceneConfigError",
    "make_scene",
]
