"""Which version of each scene a demonstration store was recorded with, and the check that
refuses a store of an older version for training.

A scene's version changes whenever a change to the scene or its expert changes what a
recorded episode of a given seed looks like (start pose, object placement, camera, expert
behaviour, recorded keys). ``python -m legs_f2f.collect`` writes ``{"scene": name,
"scene_version": N}`` into the store's attributes; training commands call
:func:`check_store_version` on every store they open. The table lives on the learning side
(it is plain data) so that training runs with ``policy`` installed alone; the scenes read
their version from it.

Versions (each recorded floating-gripper episode of a seed is the same within a version)::

    scene              version  what its episodes are
    carrot_handover    1        first versioned stores: UMI keys + ``action_gripper_width``
                       2        the hand's grip holds the carrot's orientation (weld
                                torquescale 30): no more carrot rolling in the hand up to
                                ``unstable`` when a palm slides across it; the expert waits
                                at its look pose until the carrot is in the wrist view (it
                                is from the first frame, so only the physics changed)
    tape_measure_hold  1        first versioned stores (the wait for the case changes
                                nothing: it is in view from the first frame in every seed)
    hammer_handover    1        first versioned stores
                       2        the start (look) pose faces the human (camera 30° below
                                horizontal, not straight down); the expert waits there until
                                the hammer is in the wrist view
    pullback_car       1        first versioned stores
                       2        the expert waits at its start pose until the car is in the
                                wrist view (it used to move towards it from the first step)
                       3        the expert predicts the car from its seen pose and velocity
                                and the config's mean decay, not from the hidden launch time
    moving_banana      1        first versioned stores
                       2        the expert waits at its start pose until the banana is in
                                the wrist view (it used to move towards the invisible
                                platform's side from the first step)
    rolling_bottle     1        first versioned stores
                       2        the expert waits at its start pose until the bottle is in
                                the wrist view
"""

from __future__ import annotations

from collections.abc import Mapping

SCENE_VERSIONS: dict[str, int] = {
    "carrot_handover": 2,
    "tape_measure_hold": 1,
    "hammer_handover": 2,
    "pullback_car": 3,
    "moving_banana": 2,
    "rolling_bottle": 2,
}
"""Current version of every registered scene."""


class StoreVersionError(ValueError):
    """A store recorded with another version of its scene, or with no version at all."""


def check_store_version(attrs: Mapping[str, object], *, path: str = "store") -> str:
    """Check a store's attributes against the current scene versions.

    Args:
        attrs: the store's root attributes.
        path: the store's path, for the error message.

    Returns:
        The scene the store was recorded from.

    Raises:
        StoreVersionError: the store names no scene or version, an unknown scene, or a
            version other than the current one (with the command that recollects it).
    """
    scene, version = attrs.get("scene"), attrs.get("scene_version")
    if scene is None or version is None:
        raise StoreVersionError(
            f"{path} has no scene version in its attributes (recorded before versions "
            f"existed); recollect it with `python -m legs_f2f.collect SCENE --out {path}`"
        )
    if scene not in SCENE_VERSIONS:
        raise StoreVersionError(
            f"{path} was recorded from unknown scene {scene!r}; known: {', '.join(SCENE_VERSIONS)}"
        )
    want = SCENE_VERSIONS[str(scene)]
    if version != want:
        raise StoreVersionError(
            f"{path} holds {scene} version {version}, the current version is {want}; "
            f"recollect it with `python -m legs_f2f.collect {scene} --out NEW_STORE`"
        )
    return str(scene)


__all__ = ["SCENE_VERSIONS", "StoreVersionError", "check_store_version"]
