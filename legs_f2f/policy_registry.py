"""What ``--policy`` names on the command lines (``legs_f2f.sim``, ``legs_f2f.eval``).

    --policy expert   the scene's scripted expert, as the privileged planner variant of the
                      mode (:func:`legs_f2f.runtime.planners.make_planner`)
    --policy DIR      a directory of learned checkpoints, one per variant, loaded with
                      ``legs_f2f.runtime.learned_policy.load_bundle(DIR).policy_for_mode(mode)``
    --policy CKPT     one checkpoint directory (``CKPT/config.json`` + ``model.safetensors``):
                      it serves the modes of its variant, and an ablation of F2F-AP
                      (``no_contrastive``, ``two_points``, …) serves ``f2f``

Every name resolves to a :class:`~legs_f2f.runtime.policy_interface.Policy`; a bad one raises
:class:`PolicySpecError` whose message lists what is valid.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from legs_f2f.runtime.policy_interface import Policy

EXPERT = "expert"
VALID = f"'{EXPERT}' or a directory of learned checkpoints (a bundle)"


class PolicySpecError(ValueError):
    """A ``--policy`` value that names no policy."""


def check_policy_spec(spec: str) -> None:
    """Raise :class:`PolicySpecError` unless ``spec`` is ``expert`` or an existing directory
    (cheap, before any episode runs; the bundle itself is read by :func:`resolve_policy`)."""
    if not isinstance(spec, str) or not spec:
        raise PolicySpecError(f"policy must be {VALID}, got {spec!r}")
    if spec == EXPERT:
        return
    p = Path(spec)
    if not p.exists():
        raise PolicySpecError(f"unknown policy {spec!r}: no such directory; valid: {VALID}")
    if not p.is_dir():
        raise PolicySpecError(f"policy {spec!r} is a file, not a directory; valid: {VALID}")


def _is_checkpoint(p: Path) -> bool:
    return (p / "config.json").exists() and (p / "model.safetensors").exists()


def _checkpoint_policy(learned, ckpt: Path, mode: str) -> Policy:  # noqa: ANN001
    """One checkpoint as the policy of ``mode``: a one-variant bundle under the name the
    mode runs, if the checkpoint's variant is that one or (for ``f2f``) an ablation of it."""
    from policy.diffusion.checkpoint import CheckpointError, read_config

    try:
        name = read_config(ckpt)["variant"]["name"]
    except (CheckpointError, KeyError) as e:
        raise learned.BundleError(f"{ckpt}: {e}") from None
    if mode not in learned.MODE_VARIANTS:
        raise learned.BundleError(
            f"unknown mode {mode!r}; valid: {', '.join(learned.MODE_VARIANTS)}"
        )
    want = learned.MODE_VARIANTS[mode]
    main = set(learned.MODE_VARIANTS.values())
    if name != want and not (mode == "f2f" and name not in main):
        serves = [m for m, v in learned.MODE_VARIANTS.items() if v == name] or ["f2f"]
        raise learned.BundleError(
            f"checkpoint {ckpt} holds variant {name!r}, which serves mode(s) "
            f"{', '.join(serves)}, not {mode!r}"
        )
    return learned.Bundle(path=ckpt, variants={want: ckpt}).policy_for_mode(mode)


def resolve_policy(
    spec: str,
    *,
    scene: str,
    mode: str,
    dt: float = 0.1,
    chunk_len: int = 16,
) -> Policy:
    """The policy ``spec`` names, for ``mode`` on ``scene``.

    Args:
        spec: ``expert`` or a directory of learned checkpoints.
        scene: the scene's name (the expert is the scene's).
        mode: the inference mode (picks the planner variant or the bundle's checkpoint).
        dt: action interval [s] (expert).
        chunk_len: actions per chunk (expert).

    Raises:
        PolicySpecError: for anything else than ``expert`` or a directory, for a directory
            in a build without learned bundles, or a directory that holds no bundle (the
            bundle loader's message).
    """
    check_policy_spec(spec)
    if spec == EXPERT:
        from legs_f2f.runtime.planners import make_planner

        return make_planner(scene, mode, dt=dt, horizon=chunk_len)
    try:
        learned = importlib.import_module("legs_f2f.runtime.learned_policy")
    except ModuleNotFoundError as e:
        if e.name != "legs_f2f.runtime.learned_policy":
            raise
        raise PolicySpecError(
            f"policy {spec!r} is a directory, but learned bundles are not available in this "
            f"build (no legs_f2f.runtime.learned_policy); valid here: '{EXPERT}'"
        ) from None
    try:
        if _is_checkpoint(Path(spec)):
            return _checkpoint_policy(learned, Path(spec), mode)
        return learned.load_bundle(Path(spec)).policy_for_mode(mode)
    except learned.BundleError as e:
        raise PolicySpecError(f"policy {spec!r}: {e}; valid: {VALID}") from e
