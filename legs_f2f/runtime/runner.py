"""Drives a scene episode through an inference mode, on the simulation clock or the wall clock.

The one episode loop: the evaluation (any mode, any latency), the zero-latency episode of
the demonstrations and the expert figures (:func:`legs_f2f.episode.run_episode`: mode
``naive_async``, a zero latency model and a live expert) and a controller in another
process (``driver=``) all run it. Per control tick (2 ms) at robot time ``t``, in this
order::

    2 job to compute?  build PolicyInput (mode) -> policy -> ActionChunk
                       (oracle: computed at t_obs + H·δt with the true observation then)
    3 job ready?       stamp, insert into the ActionQueue with now = t_effect (stale actions
                       dropped); the policy side knows the chunk from here on (s(t+H), RTC)
    4 update due?      t >= t_effect: the EEChunk goes to the embodiment's trajectory buffer
    5 policy idle?     request: async: a frame not used yet (>= replan_steps·δt newer);
                       sync: the last chunk played out and a frame captured since;
                       a job requested now whose compute time has come runs 2-4 again now
    6 embodiment tick, scene.step(); on_frame at a camera period; verdict and tail
    1 camera period?   capture Observation(t_c = the new time) -> ObservationBuffer,
                       arriving at t_c + Δo (the frame of t = 0 is taken after the resets)

    capture t_c ──Δo──▶ start ──Δi──▶ ready ──Δc──▶ effect      (one job)

At zero latency a frame captured at t arrives at t, its job starts, is computed and is in
the controller at t, in the tick of t: the chunk computed on the scene of t is executed from
t, as the experts are written. With a positive latency the second pass of 2-4 computes the
new job a tick earlier than the first pass of the next tick would, on the same input (its
window, the same queue, the odom of its capture); it is queued in that tick only if Δi is
under one control period, so the evaluation's episodes are those of the loop before.

Odom: a frame is expressed in the odom the robot believed in when it was captured, the
driver's ``T_odom_world_at(t_capture)`` (the Go2's pose sensor drifts ≈ 4 mm/√s; identity
for the floating gripper, the UR5e's odom is the world), and every policy input carries that
same odom of its observation's capture time as ``PolicyInput.T_odom_world`` (the oracle's:
t_obs + H·δt, when its true observation is taken), never the odom of "now".

With the simulation clock every delay is exact and drawn from the episode's generator, so
the same seed and mode give the same trajectory however slow the machine is. With the wall
clock the policy runs in a worker thread, the simulation is paced to real time, and Δi is
what the call really took (``oracle`` needs the simulation clock).

The oracle's true future also carries, when the run renders images, the target object's mask
(the robot hidden, as the dataset records it: :meth:`legs_f2f.data.frames.FrameCapture.
object_mask`) of every frame of the episode up to t_obs + H·δt, so a learned oracle labels
the true flow exactly as the demonstrations were labelled; only ``oracle`` renders them, so
the other modes cost what they did.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from legs_f2f.data.frames import FrameCapture
from legs_f2f.driver import Driver, make_driver
from legs_f2f.runtime.latency import LatencyModel
from legs_f2f.runtime.modes import Mode
from legs_f2f.runtime.obs_buffer import Observation, ObservationBuffer, ObservationWindow
from legs_f2f.runtime.policy_interface import ActionChunk, FutureObservation, Policy, PolicyInput
from legs_f2f.scenes.base import Evaluation, Scene
from legs_f2f.scenes.handover import HandoverScene
from wbc.messages import ChunkError, EEChunk

CLOCKS = ("sim", "wall")
_TOL = 1e-6  # [s] events closer than this to a tick happen at that tick


class RunnerError(ValueError):
    """Bad runner settings, or a mode the clock cannot run."""


@dataclass(frozen=True, kw_only=True)
class RunnerConfig:
    """Settings of :class:`AsyncRunner`.

    Attributes:
        clock: ``sim`` (exact, deterministic; the default) or ``wall`` (threaded inference).
        render: render the wrist camera into each frame (learned policies need it); in
            ``oracle`` also the target's mask of each frame (the learned oracle labels its
            flow from them).
        camera: the camera rendered when ``render``.
        image_size: (height, width) of rendered frames [px], None for the scene's.
        tail_s: simulated time run after the verdict [s].
        record: keep the commanded and measured tcp trajectory (for tests and plots).
    """

    clock: str = "sim"
    render: bool = False
    camera: str = "wrist_cam"
    image_size: tuple[int, int] | None = None
    tail_s: float = 0.0
    record: bool = False

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise RunnerError(f"unknown clock {self.clock!r}; valid: {', '.join(CLOCKS)}")
        if not (isinstance(self.tail_s, int | float) and 0.0 <= self.tail_s <= 10.0):
            raise RunnerError(f"tail_s must be in [0, 10] s, got {self.tail_s!r}")


@dataclass(kw_only=True)
class RunStats:
    """What the runtime did in one episode.

    Attributes:
        chunks: chunks computed.
        updates: updates handed to the controller.
        actions_received: actions in all chunks.
        actions_stale: actions dropped because their time had passed.
        fully_stale: chunks with no action left.
        obs_age_s: age of t_obs when each job started [s].
        inference_s: Δi of each job [s] (measured with the wall clock).
        delay_s: effect time − t_obs of each chunk [s].
        refused: updates the trajectory buffer refused.
    """

    chunks: int = 0
    updates: int = 0
    actions_received: int = 0
    actions_stale: int = 0
    fully_stale: int = 0
    obs_age_s: list[float] = field(default_factory=list)
    inference_s: list[float] = field(default_factory=list)
    delay_s: list[float] = field(default_factory=list)
    refused: int = 0

    def to_dict(self) -> dict:
        def med(x: list[float]) -> float | None:
            return None if not x else round(float(np.median(x)), 4)

        return {
            "chunks": self.chunks,
            "updates": self.updates,
            "actions_received": self.actions_received,
            "actions_stale": self.actions_stale,
            "fully_stale": self.fully_stale,
            "median_obs_age_s": med(self.obs_age_s),
            "median_inference_s": med(self.inference_s),
            "median_delay_s": med(self.delay_s),
            "refused": self.refused,
        }


@dataclass(kw_only=True)
class RunResult:
    """One episode through the runtime.

    Attributes:
        seed: the episode seed.
        evaluation: the scene's verdict.
        stats: runtime figures.
        log_t: (K,) tick times [s] (empty unless ``record``).
        log_tcp: (K, 3) measured tcp position in world [m].
        log_sent: every update sent: (effect time, timestamps (n,)).
        duration_s: simulated time run [s].
        controller_stats: the driver's counters (``asdict`` of its ``stats``: the whole-body
            controller's, or the remote link's), None for the floating gripper.
    """

    seed: int
    evaluation: Evaluation
    stats: RunStats
    log_t: np.ndarray
    log_tcp: np.ndarray
    log_sent: list[tuple[float, np.ndarray]]
    duration_s: float = 0.0
    controller_stats: dict | None = None

    def to_dict(self) -> dict:
        from legs_f2f.episode import outcome_dict

        return {**outcome_dict(self.seed, self.evaluation), "runtime": self.stats.to_dict()}


@dataclass(kw_only=True)
class _Job:
    t_start: float
    window: ObservationWindow
    t_compute: float
    dt_i: float
    dt_c: float
    chunk: ActionChunk | None = None
    future: Future | None = None
    t_ready: float | None = None
    stamps: np.ndarray | None = None
    inserted: bool = False


class AsyncRunner:
    """Runs episodes of ``scene`` with ``policy`` through ``mode``.

    Args:
        scene: a registered scene (any robot it supports).
        policy: the policy (its ``reset(seed)`` is called after the scene's reset), or None
            when the policy side is outside the loop and sends its chunks between ticks
            (:meth:`episode`).
        mode: the mode logic (with its latency model).
        config: clock and recording settings.
        driver: the embodiment's driver, reused by every episode (e.g. a
            :class:`~legs_f2f.remote_driver.RemoteDriver` for a controller in another
            process); None makes a fresh :func:`~legs_f2f.driver.make_driver` per episode.

    Raises:
        RunnerError: ``oracle`` on the wall clock.
    """

    def __init__(
        self,
        scene: Scene,
        policy: Policy | None,
        mode: Mode,
        config: RunnerConfig | None = None,
        driver: Driver | None = None,
    ) -> None:
        self.scene, self.policy, self.mode = scene, policy, mode
        self._driver = driver
        self.config = RunnerConfig() if config is None else config
        if self.config.clock == "wall" and mode.name == "oracle":
            raise RunnerError(
                "mode 'oracle' needs the simulation clock (it waits for the true "
                "future); use clock='sim'"
            )
        sc = scene.config.sim
        self._ticks_frame = sc.steps_per_frame // sc.steps_per_control
        self._control_dt = sc.control_dt
        self._masks: FrameCapture | None = None  # the oracle's target masks (with images)
        if mode.name == "oracle" and self.config.render:
            size = self.config.image_size or sc.image_size
            self._masks = FrameCapture(
                scene.sim, target=scene.target, camera=self.config.camera, size=tuple(size)
            )

    @property
    def latency(self) -> LatencyModel:
        return self.mode.latency

    # --- observation ----------------------------------------------------------------------

    def _capture(self, driver: Driver, t: float, t_arrival: float) -> Observation:
        s = self.scene
        T_ow = driver.T_odom_world_at(t)  # the odom the robot believes in at capture
        truth = s.sim.truth()
        st = driver.robot_state()  # the robot's own estimate (the gripper's: tracked pose)
        tcp, width = np.asarray(st.T_odom_tcp), float(st.gripper_width)
        objects, vel = {}, {}
        R = T_ow[:3, :3]
        for name, T in truth.objects.items():
            objects[name] = T_ow @ T
            v = truth.object_vel[name]
            vel[name] = np.concatenate([R @ v[:3], R @ v[3:]])
        privileged: dict[str, object] = {"holding": bool(s.holding())}
        if isinstance(s, HandoverScene):
            privileged["hand_phase"] = s.hand.phase
        image = None
        if self.config.render:
            image = s.sim.render(self.config.camera, self.config.image_size)
        return Observation(
            t_capture=t,
            t_arrival=t_arrival,
            T_odom_tcp=tcp,
            gripper_width=width,
            image=image,
            objects=objects,
            object_vel=vel,
            privileged=privileged,
        )

    def _true_future(
        self, driver: Driver, t: float, masks: list[tuple[float, np.ndarray]]
    ) -> FutureObservation:
        """The true observation at ``t``, with ``masks`` ((capture time, target mask) of
        every frame so far) up to ``t`` when the run renders them."""
        f = self._capture(driver, t, t)
        mask_t = mask_m = None
        if self._masks is not None:
            upto = [(tc, m) for tc, m in masks if tc <= t + _TOL]
            mask_t = np.array([tc for tc, _ in upto])
            mask_m = np.stack([m for _, m in upto])
        return FutureObservation(
            t=t,
            source="true",
            image=f.image,
            objects=f.objects,
            object_vel=f.object_vel,
            privileged=f.privileged,
            mask_timestamps=mask_t,
            object_masks=mask_m,
        )

    # --- the loop -------------------------------------------------------------------------

    def run(
        self,
        seed: int,
        *,
        on_reset: Callable[[Scene], None] | None = None,
        on_frame: Callable[[Scene], None] | None = None,
        on_update: Callable[[float, EEChunk], None] | None = None,
    ) -> RunResult:
        """One episode from ``scene.reset(seed)`` to the verdict (plus ``tail_s``).

        Latency draws come from ``default_rng([seed, 1])``, separate from the scene's own
        generator, so a mode with fixed delays and one with jitter see the same world.

        Args:
            seed: episode seed (>= 0).
            on_reset: called once with the scene after the resets, before the first action
                (t = 0), e.g. to record the first dataset frame; it must not change the
                simulation.
            on_frame: called with the scene at every camera period after t = 0 (right after
                the control tick that ends on it, before the verdict's tail is checked),
                e.g. to record a dataset frame or a video frame; it must not change the
                simulation.
            on_update: called with ``(t, update)`` when an update goes to the controller
                (after the driver took it).
        """
        ticks = self.episode(seed, on_reset=on_reset, on_frame=on_frame, on_update=on_update)
        while True:
            try:
                next(ticks)
            except StopIteration as done:
                return done.value

    def episode(
        self,
        seed: int,
        *,
        on_reset: Callable[[Scene], None] | None = None,
        on_frame: Callable[[Scene], None] | None = None,
        on_update: Callable[[float, EEChunk], None] | None = None,
    ) -> Generator[Evaluation | ChunkError | None, EEChunk | None, RunResult]:
        """:meth:`run` one control tick at a time: the loop itself, as a generator.

        It yields the scene's evaluation after the resets and after every tick, and returns
        the :class:`RunResult` (``StopIteration.value``). Between two ticks the caller may
        ``send`` EEChunks (odom, its own stamps and seq): each goes to the driver at once, as
        an update due now, and ``send`` answers None, or the controller's
        :class:`~wbc.messages.ChunkError` if it refused it (the old trajectory stays); then
        ``next`` runs the next tick. This is how a policy side outside the loop
        (:class:`~legs_f2f.scenes.gym_env.SceneEnv`, whose caller is the policy) drives it;
        with ``policy`` None the loop captures no frames and requests nothing.
        """
        s, mode, cfg = self.scene, self.mode, self.config
        c = mode.config
        driver = make_driver(s) if self._driver is None else self._driver
        s.reset(seed)
        driver.reset()
        if self.policy is not None:
            self.policy.reset(seed)
        if on_reset is not None:
            on_reset(s)
        rng = np.random.default_rng([int(seed), 1])
        obs = ObservationBuffer(capacity=max(64, 2 * mode.n_obs_steps))
        queue = mode.make_queue()
        stats = RunStats()
        jobs: list[_Job] = []
        updates: list[tuple[float, EEChunk]] = []
        t_free = -math.inf  # when the policy can start the next inference
        last_obs_t = -math.inf
        play_until = -math.inf  # sync: the last stamp of the last update
        marked = False
        log_t: list[float] = []
        log_tcp: list[np.ndarray] = []
        wall = cfg.clock == "wall"
        pool = ThreadPoolExecutor(max_workers=1) if wall else None
        wall0, sim0 = time.perf_counter(), s.time
        max_ticks = int(math.ceil((s.config.timeout_s + cfg.tail_s + 1.0) / self._control_dt))
        t_end: float | None = None
        masks: list[tuple[float, np.ndarray]] = []  # oracle: (t_capture, target mask)

        def capture(t: float) -> None:
            """Step 1: the frame of ``t`` into the buffer (and its target mask, oracle)."""
            obs.push(self._capture(driver, t, t + self.latency.obs.sample(rng)))
            if self._masks is not None:
                masks.append((t, self._masks.object_mask()))

        def serve(t: float) -> None:
            """Steps 2-4: compute due jobs, queue ready chunks, hand due updates down."""
            nonlocal jobs, t_free, play_until, marked
            # 2 compute
            for j in jobs:
                if j.chunk is None and j.future is None and j.t_compute <= t + _TOL:
                    true_future = None
                    if mode.name == "oracle":
                        true_future = self._true_future(driver, t, masks)
                    t_seen = t if true_future is not None else j.window.t
                    inp = mode.build_input(  # in the odom of the observation's capture
                        j.window, queue, true_future, driver.T_odom_world_at(t_seen)
                    )
                    if wall:
                        j.future = pool.submit(_timed_call, self.policy, inp)
                    else:
                        j.chunk = _checked(self.policy(inp), inp)
                        j.t_ready = max(j.t_start + j.dt_i, j.t_compute)
                if j.future is not None and j.chunk is None and j.future.done():
                    chunk, took = j.future.result()
                    j.chunk = _checked(chunk, None)
                    j.dt_i = took
                    j.t_ready = max(j.t_start + took, t)
                    t_free = j.t_ready
            # 3 ready -> queue
            for j in jobs:
                if j.chunk is not None and not j.inserted and j.t_ready <= t + _TOL:
                    t_eff = j.t_ready + j.dt_c
                    if mode.name == "oracle":
                        t_eff = max(j.t_start + j.dt_i + j.dt_c, j.t_compute)
                    j.stamps = mode.stamps(j.window.t, len(j.chunk), t_resume=t_eff)
                    n = len(j.stamps)
                    rep = queue.insert(
                        j.stamps, j.chunk.T_odom_tcp[:n], j.chunk.gripper_width[:n], now=t_eff
                    )
                    j.inserted = True
                    stats.chunks += 1
                    stats.actions_received += rep.received
                    stats.actions_stale += rep.stale
                    stats.fully_stale += rep.chunk is None
                    stats.inference_s.append(j.dt_i)
                    stats.delay_s.append(t_eff - j.window.t)
                    if rep.chunk is not None:
                        updates.append((t_eff, rep.chunk))
                        play_until = max(play_until, rep.chunk.t_end)
            jobs = [j for j in jobs if not j.inserted]
            # 4 updates due
            while updates and updates[0][0] <= t + _TOL:
                _, ch = updates.pop(0)
                try:
                    driver.add(ch, t)
                except ChunkError:
                    stats.refused += 1
                else:
                    stats.updates += 1
                    if on_update is not None:
                        on_update(t, ch)
                if not marked:
                    s.mark_action(t)
                    marked = True

        def request(t: float) -> bool:
            """Step 5: start a job on the newest frame if the policy is idle and wants one."""
            nonlocal t_free, last_obs_t
            idle = t + _TOL >= t_free and (not c.blocking or not jobs)
            if t_end is not None or not idle:
                return False
            got = obs.arrived(t)
            if not got:
                return False
            f = got[-1]
            if c.blocking:
                ok = not updates and f.t_capture >= play_until - _TOL
            else:
                ok = f.t_capture >= last_obs_t + c.replan_steps * c.dt - _TOL
            if not ok:
                return False
            t_start = max(f.t_arrival, t_free)
            window = obs.window(t_start, mode.n_obs_steps)
            dt_i = self.latency.inference.sample(rng)
            dt_c = self.latency.controller.sample(rng)
            t_compute = t_start
            if mode.name == "oracle":
                t_compute = window.t + mode.H * c.dt
            jobs.append(
                _Job(t_start=t_start, window=window, t_compute=t_compute, dt_i=dt_i, dt_c=dt_c)
            )
            stats.obs_age_s.append(t_start - window.t)
            last_obs_t = f.t_capture
            t_free = math.inf if wall else t_start + dt_i
            return True

        def external(msg: EEChunk | None) -> Generator[ChunkError | None, EEChunk | None, None]:
            """Updates sent from outside between two ticks, each due now."""
            nonlocal marked
            while msg is not None:
                try:
                    driver.add(msg, s.time)
                except ChunkError as e:
                    stats.refused += 1
                    msg = yield e
                    continue
                stats.updates += 1
                if not marked:
                    s.mark_action(s.time)
                    marked = True
                if on_update is not None:
                    on_update(s.time, msg)
                msg = yield None

        try:
            # 1 camera: the frame of t = 0
            if self.policy is not None:
                capture(s.time)
            yield from external((yield s.evaluate()))
            for tick in range(max_ticks):
                t = s.time
                serve(t)
                # a job requested now whose time has come (zero latency) runs in this tick
                if self.policy is not None and request(t):
                    serve(t)
                # 6 act
                driver.tick(t)
                ev = s.step()
                if cfg.record:
                    log_t.append(s.time)
                    log_tcp.append(s.sim.truth().T_world_tcp[:3, 3].copy())
                frame_due = (tick + 1) % self._ticks_frame == 0
                if frame_due and on_frame is not None:
                    on_frame(s)
                if ev.done and t_end is None:
                    t_end = s.time
                if t_end is not None and s.time >= t_end + cfg.tail_s:
                    break
                # 1 camera: the frame of the next tick's time
                if frame_due and self.policy is not None:
                    capture(s.time)
                if wall:
                    ahead = (s.time - sim0) - (time.perf_counter() - wall0)
                    if ahead > 0.0:
                        time.sleep(ahead)
                yield from external((yield ev))
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        return RunResult(
            seed=int(seed),
            evaluation=s.evaluate(),
            stats=stats,
            log_t=np.array(log_t),
            log_tcp=np.array(log_tcp).reshape(-1, 3),
            log_sent=list(queue.sent),
            duration_s=float(s.time),
            controller_stats=None if driver.stats is None else asdict(driver.stats),
        )


def _timed_call(policy: Policy, inp: PolicyInput) -> tuple[ActionChunk, float]:
    t0 = time.perf_counter()
    out = policy(inp)
    return out, time.perf_counter() - t0


def _checked(chunk: object, inp: PolicyInput | None) -> ActionChunk:
    if not isinstance(chunk, ActionChunk):
        raise RunnerError(f"policy returned a {type(chunk).__name__}, expected an ActionChunk")
    if inp is not None and len(chunk) < 1:
        raise RunnerError("policy returned an empty chunk")
    return chunk
