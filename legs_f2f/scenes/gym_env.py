"""A Gymnasium-style environment around a registered scene (without depending on gymnasium).

One ``step`` is one policy period (``POLICY_PERIOD_S`` = 0.1 s): the action is the EE chunk
the embodiment follows from now on, and the simulation advances 50 control periods (2 ms)
with the embodiment tracking it, or fewer if the scene reaches its verdict first::

    obs, info = env.reset(seed=0)
    t ──step(chunk)──▶ t + 0.1 ──step(chunk)──▶ t + 0.2 …   (terminated / truncated: reset)
         chunk point k is stamped t + k·0.1 (dict actions) or carries its own stamps (EEChunk)

The episode runs on the runtime's one loop (:meth:`legs_f2f.runtime.runner.AsyncRunner.
episode`, zero latency, no policy inside it: this environment's caller is the policy side);
``step`` sends the chunk between two ticks and runs the ticks of one period.

The observation is what the robot senses, never the simulation's ground truth about the
task's objects: the wrist image, the TCP pose in odom, the measured gripper width and the
robot clock. The reward is sparse: 1.0 on the step where the scene's success rule holds,
else 0.0. ``terminated`` is the scene's verdict (success or a failure other than the time
limit); ``truncated`` is the scene's ``timeout``. ``info`` carries the evaluation.

>>> env = SceneEnv("carrot_handover")
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(
...     {"pos": obs["eef_pos"][None], "quat_wxyz": obs["eef_quat_wxyz"][None],
...      "gripper_width": obs["gripper_width"]})
>>> env.close()
"""

from __future__ import annotations

import math
from collections.abc import Generator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from legs_f2f.driver import DriverError, make_driver
from legs_f2f.models.gripper import STROKE
from legs_f2f.runtime.latency import LatencyModel
from legs_f2f.runtime.modes import Mode, ModeConfig
from legs_f2f.runtime.runner import AsyncRunner
from legs_f2f.scenes import SCENES, SceneConfig, SceneConfigError, make_scene
from legs_f2f.scenes.base import Evaluation, Scene
from policy.obs_schema import GYM_ACTION, GYM_ACTION_KEYS, GYM_OBSERVATION
from wbc.messages import MAX_CHUNK_LEN, ChunkError, EEChunk
from wbc.se3 import mat_to_quat_batch

POLICY_PERIOD_S = 0.1  # [s] one env step; dict actions are stamped t + k·POLICY_PERIOD_S
WRIST_CAMERA = "wrist_cam"
ACTION_KEYS = GYM_ACTION_KEYS  # ("pos", "quat_wxyz", "gripper_width"), policy.obs_schema
_ZERO_LATENCY = LatencyModel(obs=0.0, inference=0.0, controller=0.0)
WIDTH_MARGIN = 0.005  # [m] the measured width may read slightly outside [0, STROKE]


class SceneEnvError(RuntimeError):
    """The environment cannot do what was asked (unsupported robot, step before reset, …)."""


@dataclass(frozen=True, kw_only=True)
class Box:
    """A box-shaped space: an array of ``shape`` and ``dtype`` with ``low <= x <= high``.

    Attributes:
        shape: the array's shape; ``None`` marks a free dimension (the chunk length N).
        dtype: numpy dtype name (``"uint8"``, ``"float64"``).
        low: lower bound of every element.
        high: upper bound of every element.
    """

    shape: tuple[int | None, ...]
    dtype: str
    low: float
    high: float

    def __post_init__(self) -> None:
        np.dtype(self.dtype)  # raises TypeError for an unknown dtype
        if not all(d is None or (isinstance(d, int) and d >= 0) for d in self.shape):
            raise ValueError(f"shape must hold ints >= 0 or None, got {self.shape}")
        if not self.low <= self.high:
            raise ValueError(f"low must be <= high, got {self.low} > {self.high}")

    def contains(self, x: Any) -> bool:
        """True when ``x`` has this shape (any size on a free dimension), this dtype's kind
        and every element finite (for floats) and within bounds."""
        a = np.asarray(x)
        if a.ndim != len(self.shape) or any(
            d is not None and d != n for d, n in zip(self.shape, a.shape, strict=True)
        ):
            return False
        if np.dtype(self.dtype).kind != a.dtype.kind and not (
            np.dtype(self.dtype).kind == "f" and a.dtype.kind in "iu"
        ):
            return False
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            return False
        return bool(np.all(a >= self.low) and np.all(a <= self.high))


_OBS_BOUNDS = {  # key -> (low, high); keys, shapes and dtypes are policy.obs_schema's
    "rgb": (0, 255),
    "eef_pos": (-math.inf, math.inf),
    "eef_quat_wxyz": (-1.0, 1.0),
    "gripper_width": (-WIDTH_MARGIN, STROKE + WIDTH_MARGIN),
    "t": (0.0, math.inf),
}
_ACTION_BOUNDS = {
    "pos": (-math.inf, math.inf),
    "quat_wxyz": (-1.0 - 1e-3, 1.0 + 1e-3),
    "gripper_width": (0.0, math.inf),  # wider than STROKE is clipped by the fingers' range
}


def _observation_space(image_size: tuple[int, int]) -> dict[str, Box]:
    dims = {"H": image_size[0], "W": image_size[1]}
    return {
        f.key: Box(
            shape=tuple(dims.get(d, d) for d in f.shape),
            dtype=f.dtype,
            low=_OBS_BOUNDS[f.key][0],
            high=_OBS_BOUNDS[f.key][1],
        )
        for f in GYM_OBSERVATION
    }


ACTION_SPACE: dict[str, Box] = {
    f.key: Box(
        shape=tuple(None if d == "N" else d for d in f.shape),
        dtype=f.dtype,
        low=_ACTION_BOUNDS[f.key][0],
        high=_ACTION_BOUNDS[f.key][1],
    )
    for f in GYM_ACTION
}
"""The dict action: N (1..MAX_CHUNK_LEN) points, tcp pose in odom and width [m]."""


class SceneEnv:
    """A registered scene as a Gymnasium-style environment (see the module docstring).

    Args:
        scene_name: a registered scene (``legs_f2f.scenes.SCENES``).
        robot: the embodiment, driven by :func:`legs_f2f.driver.make_driver`: ``gripper``
            (the floating UMI gripper) by
            :class:`~legs_f2f.floating_gripper.FloatingGripperDriver`, ``go2_saber`` /
            ``ur5e`` by the whole-body controller (:class:`~legs_f2f.wbc_driver.WbcDriver`).
        config: the scene's config (default: its own config class's defaults).
        image_size: (height, width) of the wrist image in the observation [px].

    Raises:
        SceneConfigError: unknown scene or robot (the message lists the valid ones), bad
            config, bad image size.
        SceneEnvError: a robot no driver of :mod:`legs_f2f.driver` can drive.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        scene_name: str,
        robot: str = "gripper",
        config: SceneConfig | None = None,
        image_size: tuple[int, int] = (96, 96),
    ) -> None:
        if scene_name not in SCENES:
            raise SceneConfigError(
                f"unknown scene {scene_name!r}; valid scenes: {', '.join(SCENES)}"
            )
        try:
            h, w = (int(v) for v in image_size)
        except (TypeError, ValueError):
            raise SceneConfigError(
                f"image_size must be (height, width), got {image_size!r}"
            ) from None
        if not (16 <= h <= 2048 and 16 <= w <= 2048):
            raise SceneConfigError(f"image_size must be within 16..2048 px, got {image_size}")
        self.image_size = (h, w)
        self._scene = make_scene(scene_name, robot=robot, config=config)
        sc = self._scene.config.sim
        self._ticks = round(POLICY_PERIOD_S / sc.control_dt)
        if abs(self._ticks * sc.control_dt - POLICY_PERIOD_S) > 1e-9:
            raise SceneConfigError(
                f"policy period {POLICY_PERIOD_S} s is not a whole number of control periods "
                f"({sc.control_dt} s)"
            )
        try:  # the floating gripper's driver, or the whole-body controller's for a robot
            self._driver = make_driver(self._scene)
        except DriverError as e:
            self._scene.close()
            raise SceneEnvError(f"SceneEnv cannot drive robot {robot!r}: {e}") from e
        # the runtime's one loop with the policy side outside it: this env's caller
        self._runner = AsyncRunner(
            self._scene,
            None,
            Mode(ModeConfig(name="naive_async", dt=POLICY_PERIOD_S), _ZERO_LATENCY),
            driver=self._driver,
        )
        self._ticks_run: Generator | None = None
        self.observation_space = _observation_space(self.image_size)
        self.action_space = dict(ACTION_SPACE)
        self._np_random = np.random.default_rng()
        self._seed: int | None = None
        self._seq = -1
        self._started = False
        self._ended = False

    # --- properties ---------------------------------------------------------------------------

    @property
    def scene(self) -> Scene:
        """The wrapped scene: privileged (ground truth), for experts, scoring and tests only."""
        return self._scene

    def T_odom_world_at(self, t: float) -> np.ndarray:
        """(4, 4) where the robot's odom frame puts the world at ``t`` [s]: privileged (the
        true odom drift of a legged robot; identity for the gripper and the UR5e), for experts
        (``expert.reset(env.scene, env.T_odom_world_at)``) and tests only."""
        return np.asarray(self._driver.T_odom_world_at(float(t)), dtype=float)

    @property
    def np_random(self) -> np.random.Generator:
        """The generator that draws episode seeds when ``reset`` is given none."""
        return self._np_random

    # --- API ------------------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode.

        Args:
            seed: the scene's seed (int >= 0): same seed, same episode. ``None`` draws one from
                :attr:`np_random` (fresh entropy unless an earlier reset was given a seed, which
                also seeds it, as in Gymnasium).
            options: no options are defined; ``None`` or an empty mapping.

        Returns:
            ``(obs, info)``; ``info`` holds ``seed`` and the evaluation (see :meth:`step`).

        Raises:
            SceneConfigError: for a bad seed.
            ValueError: for unknown options.
        """
        if options:
            raise ValueError(f"SceneEnv.reset takes no options, got {sorted(options)}")
        if seed is None:
            seed = int(self._np_random.integers(2**31 - 1))
        else:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
                raise SceneConfigError(f"seed must be an int >= 0 or None, got {seed!r}")
            self._np_random = np.random.default_rng(int(seed))
        # A MuJoCo renderer's image depends on what it drew before (seen here: up to 13/255 on
        # ~1000 px of a 48×64 wrist image at the same state), so each episode gets fresh
        # renderers (~0.2 s) and the same seed gives the same pixels.
        self._scene.sim.close()
        if self._ticks_run is not None:
            self._ticks_run.close()
        self._ticks_run = self._runner.episode(int(seed))  # scene.reset, driver.reset
        ev = next(self._ticks_run)
        self._seed = int(seed)
        self._seq = -1
        self._started = True
        self._ended = False
        return self._observation(), self._info(ev)

    def step(
        self, action: EEChunk | Mapping[str, Any]
    ) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Follow ``action`` for one policy period (less if the episode ends within it).

        Args:
            action: the chunk to follow from now on ``t``: an :class:`~wbc.messages.EEChunk`
                (its own timestamps and seq, newer than the last one), or a dict with
                ``pos`` (N, 3) [m] and ``quat_wxyz`` (N, 4) (unit, wxyz), the tcp pose in odom,
                and ``gripper_width`` (N,) [m] (>= 0; wider than the stroke is clipped), its
                points stamped ``t + k·POLICY_PERIOD_S``; 1 <= N <= MAX_CHUNK_LEN.

        Returns:
            ``(obs, reward, terminated, truncated, info)``: reward 1.0 on success else 0.0;
            ``terminated`` when the scene reached its verdict for another reason than the time
            limit, ``truncated`` on ``timeout``; ``info``: ``success``, ``failure`` (a word of
            ``legs_f2f.scenes.FAILURES`` or None), ``execution_time_s`` (first action to
            success; None unless successful), ``done``, ``t_verdict`` [s], ``seed``,
            ``scene_info`` (the scene's own figures).

        Raises:
            ValueError: for a malformed action (naming the problem), before anything moves.
            SceneEnvError: before ``reset`` or after the episode ended.
        """
        if not self._started:
            raise SceneEnvError("call reset() before step()")
        if self._ended:
            raise SceneEnvError("the episode has ended (terminated or truncated); call reset()")
        s, run = self._scene, self._ticks_run
        chunk = self._chunk(action, s.time)
        refused = run.send(chunk)  # to the controller now, between two ticks of the loop
        if refused is not None:
            raise ValueError(f"invalid action: {refused}") from refused
        self._seq = chunk.seq
        ev = s.evaluate()
        for _ in range(self._ticks):
            try:
                ev = next(run)
            except StopIteration as done:  # the verdict ended the loop
                ev = done.value.evaluation
            if ev.done:
                break
        truncated = ev.done and ev.failure == "timeout"
        terminated = ev.done and not truncated
        self._ended = ev.done
        reward = 1.0 if ev.success else 0.0
        return self._observation(), reward, terminated, truncated, self._info(ev)

    def close(self) -> None:
        """Release the renderers (the environment cannot be used afterwards)."""
        if self._ticks_run is not None:
            self._ticks_run.close()
            self._ticks_run = None
        self._scene.close()
        self._started = False

    def __enter__(self) -> SceneEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals ------------------------------------------------------------------------------

    def _chunk(self, action: EEChunk | Mapping[str, Any], t: float) -> EEChunk:
        if isinstance(action, EEChunk):
            if action.seq <= self._seq:
                raise ValueError(
                    f"invalid action: EEChunk seq {action.seq} is not newer than the last "
                    f"action's seq {self._seq}"
                )
            return action
        if not isinstance(action, Mapping):
            raise ValueError(
                f"action must be an EEChunk or a dict with keys {', '.join(ACTION_KEYS)}, got "
                f"{type(action).__name__}"
            )
        missing = [k for k in ACTION_KEYS if k not in action]
        extra = sorted(str(k) for k in action if k not in ACTION_KEYS)
        if missing or extra:
            raise ValueError(
                f"action dict must have exactly the keys {', '.join(ACTION_KEYS)}; "
                f"missing {missing}, unexpected {extra}"
            )
        arrays = {}
        for k in ACTION_KEYS:
            try:
                arrays[k] = np.array(action[k], dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise ValueError(f"action[{k!r}] is not a numeric array: {e}") from None
        pos, quat, width = arrays["pos"], arrays["quat_wxyz"], arrays["gripper_width"]
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"action['pos'] must have shape (N, 3), got {pos.shape}")
        n = pos.shape[0]
        if not 1 <= n <= MAX_CHUNK_LEN:
            raise ValueError(f"action must have 1..{MAX_CHUNK_LEN} points, got N = {n}")
        if quat.shape != (n, 4):
            raise ValueError(
                f"action['quat_wxyz'] must have shape ({n}, 4) like pos, got {quat.shape}"
            )
        if width.shape != (n,):
            raise ValueError(
                f"action['gripper_width'] must have shape ({n},) like pos, got {width.shape}"
            )
        for k, a in arrays.items():
            if not np.all(np.isfinite(a)):
                i = tuple(int(v) for v in np.argwhere(~np.isfinite(a))[0])
                raise ValueError(f"action[{k!r}] has a non-finite value at index {i}")
        if np.any(width < 0.0):
            i = int(np.argmax(width < 0.0))
            raise ValueError(f"action['gripper_width'][{i}] = {width[i]!r} is negative")
        try:
            return EEChunk.from_pos_quat(
                seq=self._seq + 1,
                timestamps=t + POLICY_PERIOD_S * np.arange(n),
                pos=pos,
                quat_wxyz=quat,
                gripper_width=width,
            )
        except ChunkError as e:  # e.g. a quaternion that is not unit
            raise ValueError(f"invalid action: {e}") from e

    def _observation(self) -> dict[str, Any]:
        s, drv = self._scene, self._driver
        st = drv.robot_state()  # the controller's estimate; the gripper's tracked pose
        T_odom_tcp, width = np.asarray(st.T_odom_tcp, float), float(st.gripper_width)
        return {
            "rgb": s.sim.render(WRIST_CAMERA, self.image_size),
            "eef_pos": T_odom_tcp[:3, 3].copy(),
            "eef_quat_wxyz": mat_to_quat_batch(T_odom_tcp[:3, :3]),
            "gripper_width": np.array([width]),
            "t": float(s.time),
        }

    def _info(self, ev: Evaluation) -> dict[str, Any]:
        return {
            "seed": self._seed,
            "done": bool(ev.done),
            "success": bool(ev.success),
            "failure": ev.failure,
            "execution_time_s": ev.execution_time_s,
            "t_verdict": float(ev.t) if ev.done else None,
            "scene_info": dict(ev.info),
        }


__all__ = ["ACTION_SPACE", "POLICY_PERIOD_S", "Box", "SceneEnv", "SceneEnvError"]
