"""The runtime as the learned-policy benchmarks run a bundle's policy in closed loop.

Not a benchmark: ``diffusion_closed_loop.py`` and ``diffusion_vs_expert.py`` import it (a
script's folder is the first entry of ``sys.path``), so the two run a mode the same way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from legs_f2f.runtime.latency import LatencyModel
    from legs_f2f.runtime.policy_interface import Policy
    from legs_f2f.runtime.runner import AsyncRunner
    from legs_f2f.scenes.base import Scene


def learned_runner(
    scene: Scene, policy: Policy, mode: str, latency: LatencyModel, size: int
) -> AsyncRunner:
    """An :class:`~legs_f2f.runtime.runner.AsyncRunner` for a learned policy.

    Mode ``mode`` at its default :class:`~legs_f2f.runtime.modes.ModeConfig` (δt 0.1 s,
    chunks of 16) with the future provider its privileged planner uses
    (:func:`~legs_f2f.runtime.planners.make_provider`), on the simulation clock, the wrist
    camera rendered into every frame.

    Args:
        scene: the :class:`~legs_f2f.scenes.base.Scene` to run on.
        policy: the policy called at every inference (a ``LearnedPolicy``, or one wrapping it).
        mode: an inference mode name (``sync``, ``naive_async``, ``vlash``, ``mf_umi``, ``f2f``).
        latency: the :class:`~legs_f2f.runtime.latency.LatencyModel` of the run.
        size: side of the rendered square frames [px] (the bundle's training size, 96).

    Returns:
        The runner; ``runner.run(seed)`` plays one episode.
    """
    from legs_f2f.runtime.modes import Mode, ModeConfig
    from legs_f2f.runtime.planners import make_provider
    from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig

    m = Mode(ModeConfig(name=mode), latency, make_provider(mode))
    return AsyncRunner(scene, policy, m, RunnerConfig(render=True, image_size=(size, size)))
