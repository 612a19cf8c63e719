"""The grasp-and-lift scoring rule shared by the scenes whose task is "grasp it and lift it".

Success: held, with the object at least ``lift_height`` clear, for ``hold_s`` in a row (the
moment of success: the start of that lift). Failure ``dropped``: held once, then not held
for ``drop_s``. What "clear" is measured from, what counts as ``missed`` and what goes in
the scene's info stay with the scene.
"""

from __future__ import annotations

from legs_f2f.scenes.base import SceneConfig, check_range


def check_lift_config(config: SceneConfig) -> None:
    """Check a config's ``lift_height`` [m], ``hold_s`` and ``drop_s`` [s].

    Raises:
        SceneConfigError: for a value out of range.
    """
    check_range("(0, lift_height)", (0.0, config.lift_height), 0.0, 0.5)
    check_range("(drop_s, hold_s)", (config.drop_s, config.hold_s), 0.01, 10.0)


class LiftRule:
    """One episode's state of the held / dropped / lifted rule.

    Args:
        lift_height: clearance that counts as lifted [m].
        hold_s: lifted and held this long is a success [s].
        drop_s: not held this long, once held, is a drop [s].
    """

    def __init__(self, lift_height: float, hold_s: float, drop_s: float) -> None:
        self.lift_height = lift_height
        self.hold_s = hold_s
        self.drop_s = drop_s
        self.held_once = False
        self.lost_since: float | None = None
        self.lifted_since: float | None = None

    def update(self, t: float, held: bool, clearance: float) -> tuple | None:
        """Advance the rule to time ``t`` [s]: a verdict in the form of ``Scene._score``
        (``(False, "dropped")`` or ``(True, None, t_lift)``), or None while undecided."""
        if held:
            self.held_once = True
            self.lost_since = None
        elif self.held_once and self.lost_since is None:
            self.lost_since = t
        if self.lost_since is not None and t - self.lost_since >= self.drop_s:
            return False, "dropped"
        if held and clearance >= self.lift_height:
            self.lifted_since = t if self.lifted_since is None else self.lifted_since
            if t - self.lifted_since >= self.hold_s:
                return True, None, self.lifted_since
        else:
            self.lifted_since = None
        return None
