"""Relabelled episodes (DAgger): a learned policy drives the floating gripper, the expert says
at every step what it would do from there.

A policy trained on demonstrations alone sees only the states the expert visits; its own small
errors take it to states no demonstration shows, where it errs more (the compounding error of
behaviour cloning). DAgger (Ross et al., 2011) records the states the learner visits and labels
each with the expert's action there. Per episode (10 Hz, zero latency)::

    every step t     capture o(t)                         (recorded as in a demonstration)
                     expert.plan(scene, t, T_tcp(t))      the label: L points from the
                                                          measured pose (``expert_chunk``)
    every n steps    with probability beta the expert executes the next n steps (its plan,
                     replanned each step as in a demonstration), otherwise the learner's
                     chunk from o(t-1), o(t) (run open loop for n steps, as ``sync`` runs it)

The recorded arrays are those of a demonstration plus ``expert_chunk`` (N, L, 10): position,
rot6d and width of the expert's plan, in the store's frame. Training
(:mod:`policy.diffusion.dataset`) takes a step's action targets and its s(t+H) anchor from that
plan where a store has it, and from the recorded motion otherwise. The expert reads the live
simulator (privileged, as in collection); the learner reads only the wrist frames and the
gripper's pose.

**A future-anchored learner** (``mode`` ``vlash`` or ``f2f``, latency H steps) drives the
gripper as the asynchronous runtime runs it: it is asked at t with the anchor s(t+H) taken from
the running command (the measured pose before any command, as
:meth:`~legs_f2f.runtime.action_queue.ActionQueue.state_at` gives it), its chunk runs from t+H
and the running command until then (the pose held before the first chunk), and it is asked
again every ``n_action_steps`` steps. Every step then also records ``expert_future``
(N, H + 1 + L, 10): points 0 … H-1 the running command at t … t+H-1, point H that anchor, and
points H+1 … the expert's plan from it, from t+H on (the plan's first point is the anchor's
position but the expert's own orientation, so the anchor is kept apart: the learner's chunks
are relative to the anchor it was given, orientation drift included, and the label must say
how to come back from it). The expert's plan from the measured pose labels a
learner whose chunks start at the measured pose; a future-anchored learner acts from an anchor
its own previous chunk chose, and when those chunks are slow so is the anchor (the proprio
relative to it says "slow", and the next chunk copies it): only a label from that same anchor
tells it what to do there. Training takes ``expert_future`` for the future-anchored variants
of the same H (:mod:`policy.diffusion.dataset`), ``expert_chunk`` for the others.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.data.episode_runner import EpisodeRunner, EpisodeRunnerError
from legs_f2f.experts import ExpertConfig, make_expert
from legs_f2f.runtime.obs_buffer import ObservationWindow
from legs_f2f.runtime.policy_interface import Policy, PolicyInput
from legs_f2f.scenes import Scene
from policy import rot6d
from wbc.messages import EEChunk

LABEL_HORIZON = 20  # points of each label: a 16-step chunk from t + H (H = 4)
LEARNER_MODES = ("sync", "vlash", "f2f")  # how the learner is asked (see the module docstring)


def chunk10(T: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(L, 4, 4) poses and (L,) widths -> (L, 10) [position, rot6d, width] float32."""
    return np.concatenate([rot6d.matrix_to_pose9(T), np.asarray(width)[:, None]], -1).astype(
        np.float32
    )


class _Learner:
    """The object the episode loop drives: the expert's label every step, the learner's or
    the expert's chunk to execute."""

    def __init__(self, runner: DaggerRunner, on_chunk) -> None:  # noqa: ANN001
        self.r, self._on_chunk = runner, on_chunk
        self._k = 0
        self._seq = 0
        self._use_expert = True
        self._chunk: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def period_s(self) -> float:
        return self.r._dt

    def reset(self, scene: Scene, **kwargs: object) -> None:
        self.r.labeler.reset(scene, **kwargs)
        self._k, self._seq, self._chunk = 0, 0, None

    def command_state(self, t: float) -> tuple[np.ndarray, float] | None:
        """The running command at ``t`` (the runtime's s(t+H)): its points' pose and width at
        the nearest stamp, its ends held outside; None before the first command."""
        if self._chunk is None:
            return None
        times, T, w = self._chunk
        j = int(np.argmin(np.abs(times - t)))
        return T[j].copy(), float(w[j])

    def _learned(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r = self.r
        h = r._history[-r.n_obs :]
        h = [h[0]] * (r.n_obs - len(h)) + h
        ts = np.array([x[0] for x in h])
        if abs(ts[-1] - t) > 1e-9:
            raise EpisodeRunnerError(f"the learner plans at {t} s from a frame of {ts[-1]} s")
        T = np.stack([x[1] for x in h])
        w = np.array([x[2] for x in h])
        window = ObservationWindow.from_arrays(t, ts, T, w, np.stack([x[3] for x in h]))
        H = r.horizon
        # the running command to t+H as the step at t was captured (the measured pose before
        # any command; sync: the measured pose), recorded there with its label
        pre = r._command if H else [(T[-1], float(w[-1]))]
        anchor_T, anchor_w = pre[H]
        inp = PolicyInput(
            mode=r.mode,
            obs=window,
            dt=r._dt,
            horizon=H,
            chunk_len=r.chunk_len,
            t_anchor=t + H * r._dt,
            anchor_T_odom_tcp=np.array(anchor_T),
            anchor_gripper_width=anchor_w,
        )
        a = r.policy(inp)
        times = t + r._dt * (H + np.arange(len(a.gripper_width)))
        T_new, w_new = np.asarray(a.T_odom_tcp), np.asarray(a.gripper_width)
        if H == 0:
            return times, T_new, w_new
        # until t+H the running command (the pose held before the first one), then the chunk
        return (
            np.r_[t + r._dt * np.arange(H), times],
            np.concatenate([np.stack([x[0] for x in pre[:H]]), T_new]),
            np.r_[[x[1] for x in pre[:H]], w_new],
        )

    def act(self, t: float) -> EEChunk:
        r = self.r
        if r._label is None or abs(r._label[0][0] - t) > 1e-9:
            raise EpisodeRunnerError(f"no expert label for the step at {t} s")
        if self._k % r.n_action_steps == 0:
            self._use_expert = bool(r.rng.random() < r.beta)
            if not self._use_expert:
                self._chunk = self._learned(t)
        self._k += 1
        if self._use_expert:  # the expert's plan from the measured pose, replanned every step
            times, T, w = r._label
            n = r.expert_horizon
            self._chunk = times, T, w = times[:n], T[:n], w[:n]
        else:
            times, T, w = self._chunk
        keep = times >= t - 1e-9
        times, T, w = times[keep], T[keep], w[keep]
        chunk = EEChunk(seq=self._seq, timestamps=times, T_odom_tcp=T, gripper_width=w)
        self._seq += 1
        self._on_chunk(t, chunk)
        return chunk


class DaggerRunner(EpisodeRunner):
    """Runs and records relabelled episodes of one scene with the floating gripper.

    Args:
        scene: registered scene name.
        policy: the learner (a runtime :class:`Policy`: for ``mode`` sync one that reads a
            2-frame window at t and returns its chunk from t, e.g. a ``umi`` checkpoint; for
            vlash / f2f one that returns its chunk from t+H for the anchor s(t+H)).
        beta: probability that the expert executes a segment of ``n_action_steps`` steps.
        mode: how the learner is asked, one of :data:`LEARNER_MODES`.
        horizon: H [steps] of a future-anchored mode (0 for sync).
        n_action_steps: steps a chunk runs before the next decision (default 8 in sync, 2 in
            the future-anchored modes: a 0.2 s inference at 10 Hz).
        chunk_len: actions the learner is asked for.
        n_obs: frames of the learner's window (default 2 in sync; 8 otherwise, so that f2f's
            Flow2Future has 6 frames behind each of its 2).
        phase_tolerance: the labeller's :attr:`ExpertConfig.phase_tolerance` (a segment the
            expert drives executes the labeller's plan, so it acts with the same tolerance).
        planned_close: the labeller's :attr:`ExpertConfig.planned_close` (its plans close
            the fingers where they reach the grasp).
        regrasp: the labeller's :attr:`ExpertConfig.regrasp` (a close of the learner's that
            holds nothing is given up and approached again).
        adopt_grasp: the labeller's :attr:`ExpertConfig.adopt_grasp` (a grasp the learner
            holds is kept, not opened).
        seed: the beta draws' generator (with the episode seed, see :meth:`run`).
        fps, size, camera, flow_horizon: as :class:`EpisodeRunner`.
    """

    def __init__(
        self,
        scene: str,
        policy: Policy,
        *,
        beta: float = 0.3,
        mode: str = "sync",
        horizon: int = 0,
        n_action_steps: int | None = None,
        chunk_len: int = 16,
        n_obs: int | None = None,
        phase_tolerance: float = 1.0,
        planned_close: bool = False,
        adopt_grasp: bool = False,
        regrasp: bool = False,
        seed: int = 0,
        **kwargs: object,
    ) -> None:
        if not 0.0 <= beta <= 1.0:
            raise EpisodeRunnerError(f"beta must be in [0, 1], got {beta}")
        if mode not in LEARNER_MODES:
            raise EpisodeRunnerError(
                f"unknown learner mode {mode!r}; valid: {', '.join(LEARNER_MODES)}"
            )
        if (mode == "sync") != (horizon == 0) or not 0 <= horizon <= LABEL_HORIZON // 2:
            raise EpisodeRunnerError(
                f"mode {mode!r} with horizon {horizon}: sync takes 0, vlash / f2f "
                f"1..{LABEL_HORIZON // 2} steps"
            )
        future = mode != "sync"
        n_action_steps = (2 if future else 8) if n_action_steps is None else n_action_steps
        n_obs = (8 if future else 2) if n_obs is None else n_obs
        if not 1 <= n_action_steps <= chunk_len:
            raise EpisodeRunnerError(
                f"n_action_steps must be in [1, chunk_len = {chunk_len}], got {n_action_steps}"
            )
        super().__init__(scene, **kwargs)
        self.policy, self.beta = policy, float(beta)
        self.n_action_steps, self.chunk_len, self.n_obs = n_action_steps, chunk_len, n_obs
        self.mode, self.horizon = mode, int(horizon)
        self._actor_obj: _Learner | None = None
        # the running command at t … t+H as the newest step was captured (future modes)
        self._command: list[tuple[np.ndarray, float]] = []
        self.expert_horizon = self.expert.config.horizon
        self.labeler = make_expert(
            scene,
            ExpertConfig(
                period_s=self._dt,
                horizon=max(LABEL_HORIZON, chunk_len),
                phase_tolerance=phase_tolerance,
                planned_close=planned_close,
                adopt_grasp=adopt_grasp,
                regrasp=regrasp,
            ),
        )
        self._seed = int(seed)
        self.rng = np.random.default_rng(seed)
        self._history: list[tuple[float, np.ndarray, float, np.ndarray]] = []
        self._label: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _actor(self, on_chunk) -> _Learner:  # noqa: ANN001
        self._actor_obj = _Learner(self, on_chunk)
        return self._actor_obj

    def _captured(self, scene: Scene, step: dict) -> None:
        t, T = float(step["t"]), np.asarray(step["T_tcp"])
        times, T_world, w = self.labeler.plan(scene, t, T)
        self._label = (times, T_world, w)
        step["expert_chunk"] = chunk10(T_world, w)
        if self.horizon:
            H, dt, act = self.horizon, self._dt, self._actor_obj
            now = (T, float(step["gripper_width"]))
            self._command = pre = [act.command_state(t + k * dt) or now for k in range(H + 1)]
            _, T_f, w_f = self.labeler.plan(scene, t + H * dt, pre[H][0])
            step["expert_future"] = chunk10(
                np.concatenate([np.stack([x[0] for x in pre]), T_f]),
                np.r_[[x[1] for x in pre], w_f],
            )
        self._history.append((t, T, float(step["gripper_width"]), step["frame"].rgb))
        del self._history[: -self.n_obs]

    def run(self, seed: int):  # noqa: ANN201 - as EpisodeRunner.run
        """One relabelled episode from ``seed`` (the beta draws from ``[seed, self.seed]``)."""
        self.rng = np.random.default_rng([int(seed), self._seed])
        self._history, self._label = [], None
        self.policy.reset(seed)
        return super().run(seed)


__all__ = ["LABEL_HORIZON", "LEARNER_MODES", "DaggerRunner", "chunk10"]
