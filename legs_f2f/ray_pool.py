"""Episodes on a pool of Ray actors: the parallel path of ``legs_f2f.eval`` and ``collect``.

Ray is an optional extra (``pip install -e '.[ray]'``). ``--workers N`` starts a local Ray
instance with N CPUs and N actors; ``--ray-address ADDR`` joins an existing cluster (whose
nodes must have this package installed) and starts N actors there. Each actor builds its own
worker object once (a scene, a policy, a runner) and runs tasks on it; tasks and results
are plain JSON-like dicts (numbers, strings, lists, numpy arrays), never objects of ours.

Without Ray, :func:`parallel_request` says so and how to get it, and the caller runs its
tasks serially through the same worker class, so both paths run the same code per episode.

    tasks ─▶ ActorPool(N × WorkerCls(**init)) ─▶ results (ordered, or as they finish)
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

INSTALL_HINT = "pip install -e '.[ray]' (or pip install 'ray>=2.9')"


class RayPoolError(ValueError):
    """Bad ``--workers`` / ``--ray-address`` settings."""


def ray_available() -> bool:
    """True if ``import ray`` works here."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def check_workers(workers: int, ray_address: str | None) -> None:
    """Raise :class:`RayPoolError` for a worker count below 1 or an empty address."""
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 1024:
        raise RayPoolError(f"workers must be an int in [1, 1024], got {workers!r}")
    if ray_address is not None and not (isinstance(ray_address, str) and ray_address.strip()):
        raise RayPoolError(f"ray_address must be a non-empty string or None, got {ray_address!r}")


def parallel_request(workers: int, ray_address: str | None) -> bool:
    """Whether to take the Ray path: asked for (``workers > 1`` or an address) and Ray
    imports. When asked for without Ray, prints that the run is serial and how to get Ray."""
    check_workers(workers, ray_address)
    if workers == 1 and ray_address is None:
        return False
    if ray_available():
        return True
    print(
        f"ray is not installed: running serially (asked for {workers} workers"
        + (f" at {ray_address}" if ray_address else "")
        + f"); for the parallel path: {INSTALL_HINT}"
    )
    return False


def _package_root() -> str:
    return str(Path(__file__).resolve().parents[1])


def init_ray(workers: int, ray_address: str | None = None) -> bool:
    """Start (``ray_address`` None: a local instance of ``workers`` CPUs) or join Ray, unless
    this process is already connected; returns whether it connected now."""
    import ray

    if ray.is_initialized():
        return False
    # the actors import this checkout's packages and render headless, as the driver does
    env = {
        "PYTHONPATH": os.pathsep.join(
            x for x in (_package_root(), os.environ.get("PYTHONPATH", "")) if x
        ),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl"),
        "OMP_NUM_THREADS": "1",
    }
    kw: dict = {"runtime_env": {"env_vars": env}, "log_to_driver": False}
    if ray_address is None:
        kw.update(num_cpus=workers, include_dashboard=False)
    ray.init(address=ray_address, **kw)
    return True


def run_pool(
    worker_cls: type,
    init: dict,
    method: str,
    tasks: Iterable[dict],
    *,
    workers: int,
    ray_address: str | None = None,
    ordered: bool = False,
) -> Iterator[dict]:
    """Run ``worker.method(task)`` for every task on ``workers`` Ray actors.

    Args:
        worker_cls: the worker class (module level, importable on every node); each actor
            is ``worker_cls(**init)``; it may have a ``close()``.
        init: keyword arguments of the worker (plain data).
        method: the method called with each task.
        tasks: the tasks (plain data).
        workers: number of actors (and, for a local instance, CPUs).
        ray_address: an existing cluster, or None for a local instance.
        ordered: yield the results in task order (else as they finish).

    Yields:
        Each task's result.
    """
    import ray
    from ray.util import ActorPool

    check_workers(workers, ray_address)
    started = init_ray(workers, ray_address)
    actor = ray.remote(num_cpus=1)(worker_cls)
    actors = [actor.remote(**init) for _ in range(workers)]
    pool = ActorPool(actors)
    call: Callable = lambda a, t: getattr(a, method).remote(t)  # noqa: E731
    try:
        it = pool.map(call, list(tasks)) if ordered else pool.map_unordered(call, list(tasks))
        yield from it
    finally:
        for a in actors:
            if hasattr(worker_cls, "close"):
                try:
                    ray.get(a.close.remote())
                except Exception:  # noqa: BLE001 - an actor that died has nothing to close
                    pass
            ray.kill(a)
        if started:
            ray.shutdown()


__all__ = [
    "INSTALL_HINT",
    "RayPoolError",
    "check_workers",
    "init_ray",
    "parallel_request",
    "ray_available",
    "run_pool",
]
