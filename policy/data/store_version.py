"""Which version of each scene a demonstration store was recorded with, and the check that
refuses a store of an older version for training.

A scene's version changes whenever a change to the scene or its expert changes what a
recorded episode of a given seed looks like (start pose, object placement, camera, expert
behaviour, recorded keys). ``python -m legs_f2f.collect`` writes ``{"scene": name,
"scene_version": N}`` into the store's attributes; training commands call
:func:`check_store_version` on every store they open. The table lives on the learning side
(it is plain data) so that training runs with ``policy`` installed alone; the scenes read
their version from it.
"""

from __future__ import annotations

from collections.abc import Mapping

SCENE_VERSIONS: dict[str, int] = {
    "carrot_handover": 1,
    "tape_measure_hold": 1,
    "hammer_handover": 1,
    "pullback_car": 1,
    "moving_banana": 1,
    "rolling_bottle": 1,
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
