"""Scripted privileged experts, one per scene, registered by scene name.

>>> expert = make_expert("carrot_handover")
>>> expert.reset(scene)               # the scene, already reset
>>> chunk = expert.act(scene.time)    # EEChunk: timestamps (N,), T_odom_tcp (N, 4, 4), widths
"""

from __future__ import annotations

from legs_f2f.experts.base import ExpertConfig, ExpertConfigError, ExpertPolicy
from legs_f2f.experts.carrot_handover import CarrotHandoverExpert
from legs_f2f.experts.hammer_handover import HammerHandoverExpert
from legs_f2f.experts.moving_banana import MovingBananaExpert
from legs_f2f.experts.pullback_car import PullbackCarExpert
from legs_f2f.experts.rolling_bottle import RollingBottleExpert
from legs_f2f.experts.tape_measure_hold import TapeMeasureHoldExpert

EXPERTS: dict[str, type[ExpertPolicy]] = {
    cls.scene_name: cls
    for cls in (
        CarrotHandoverExpert,
        TapeMeasureHoldExpert,
        HammerHandoverExpert,
        PullbackCarExpert,
        MovingBananaExpert,
        RollingBottleExpert,
    )
}


def make_expert(scene: str, config: ExpertConfig | None = None) -> ExpertPolicy:
    """The expert of scene ``scene``.

    Raises:
        ExpertConfigError: for a scene without an expert (the message lists those with one).
    """
    if scene not in EXPERTS:
        raise ExpertConfigError(
            f"no expert for scene {scene!r}; experts exist for: {', '.join(EXPERTS)}"
        )
    return EXPERTS[scene](config)


__all__ = ["EXPERTS", "ExpertConfig", "ExpertConfigError", "ExpertPolicy", "make_expert"]
