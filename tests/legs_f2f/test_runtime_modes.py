"""legs_f2f.runtime modes, planners and runner: anchors, discards, guidance, determinism, and
every mode end to end on a short episode of each robot."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from legs_f2f.driver import DriverError  # noqa: E402
from legs_f2f.runtime.action_queue import ActionQueue, stamp  # noqa: E402
from legs_f2f.runtime.future_providers import ConstantVelocityProvider  # noqa: E402
from legs_f2f.runtime.latency import PAPER_LATENCY, parse_latency  # noqa: E402
from legs_f2f.runtime.modes import MODES, Mode, ModeConfig, ModeError  # noqa: E402
from legs_f2f.runtime.obs_buffer import Observation, ObservationBuffer  # noqa: E402
from legs_f2f.runtime.planners import PrivilegedPlanner, make_planner, make_provider  # noqa: E402
from legs_f2f.runtime.policy_interface import FutureObservation, PolicyInput  # noqa: E402
from legs_f2f.runtime.rtc import soft_prefix_weights  # noqa: E402
from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig, RunnerError  # noqa: E402
from legs_f2f.scenes import make_scene  # noqa: E402

V = np.array([0.3, -0.1, 0.0])  # [m/s] object velocity of the synthetic windows


def _window(n: int = 6, t_last: float = 1.0) -> ObservationBuffer:
    buf = ObservationBuffer()
    for k in range(n):
        t = t_last - 0.1 * (n - 1 - k)
        T = np.eye(4)
        T[:3, 3] = np.array([0.5, 0.0, 0.4]) + V * t
        tcp = np.eye(4)
        tcp[0, 3] = 0.1 * t
        buf.push(
            Observation(
                t_capture=t,
                t_arrival=t + 0.125,
                T_odom_tcp=tcp,
                gripper_width=0.08,
                objects={"carrot": T},
                object_vel={"carrot": np.r_[V, 0, 0, 0]},
            )
        )
    return buf


def _running_queue() -> ActionQueue:
    q = ActionQueue()
    ts = stamp(0.6, 16, 0.1)
    tf = np.tile(np.eye(4), (16, 1, 1))
    tf[:, 1, 3] = ts  # the running chunk moves along y at 1 m/s
    q.insert(ts, tf, np.full(16, 0.05), now=0.6)
    return q


def test_mode_config_errors() -> None:
    with pytest.raises(ModeError, match="unknown mode 'turbo'; valid modes: sync"):
        ModeConfig(name="turbo")
    with pytest.raises(ModeError, match="naive modes"):
        ModeConfig(name="vlash", aggregation="weighted")
    with pytest.raises(ModeError, match="provider"):
        Mode(ModeConfig(name="f2f"), PAPER_LATENCY)
    with pytest.raises(ModeError, match="stale"):
        Mode(ModeConfig(name="naive_async", chunk_len=4, n_action_steps=2), PAPER_LATENCY)
    assert ModeConfig(name="mf_umi").n_obs_steps == 6
    assert ModeConfig(name="naive_async").n_obs_steps == 2


@pytest.mark.parametrize(
    ("name", "offset", "stale"),
    [
        ("naive_async", 0, 4),
        ("mf_umi", 0, 4),
        ("rtc", 0, 4),
        ("vlash", 4, 0),
        ("f2f", 4, 0),
        ("oracle", 4, 0),
    ],
)
def test_what_each_mode_discards(name: str, offset: int, stale: int) -> None:
    mode = Mode(ModeConfig(name=name), PAPER_LATENCY, ConstantVelocityProvider())
    assert mode.H == 4 and mode.offset == offset
    ts = mode.stamps(1.0, 16)
    np.testing.assert_allclose(ts[0], 1.0 + 0.1 * offset)
    rep = ActionQueue().insert(
        ts, np.tile(np.eye(4), (16, 1, 1)), np.zeros(16), now=1.0 + PAPER_LATENCY.total
    )
    assert rep.stale == stale and rep.chunk.t_start >= 1.375


def test_a_plan_horizon_keeps_the_trained_h_whatever_the_latency() -> None:
    """A policy trained for H = 4 deployed at Δ = 0.2 s (H = 2): anchor and stamps keep 4;
    the chunk takes effect after the true delay, so its first actions are not stale."""
    lat = PAPER_LATENCY.scaled_to_total(0.2)
    mode = Mode(ModeConfig(name="vlash", plan_horizon=4), lat)
    assert (mode.H, mode.H_latency, mode.offset) == (4, 2, 4)
    buf, q = _window(), _running_queue()
    inp = mode.build_input(buf.window(1.2, 2), q)
    assert inp.horizon == 4 and inp.t_anchor == pytest.approx(1.4)
    ts = mode.stamps(1.0, 16)
    rep = ActionQueue().insert(ts, np.tile(np.eye(4), (16, 1, 1)), np.zeros(16), now=1.2)
    assert ts[0] == pytest.approx(1.4) and rep.stale == 0  # a 0.2 s gap: the running chunk
    # at a longer delay than planned, the actions stamped before it are dropped
    late = Mode(ModeConfig(name="vlash", plan_horizon=4), PAPER_LATENCY.scaled_to_total(0.7))
    rep = ActionQueue().insert(late.stamps(1.0, 16), np.tile(np.eye(4), (16, 1, 1)),
                               np.zeros(16), now=1.7)  # fmt: skip
    assert late.H_latency == 7 and rep.stale == 3
    assert Mode(ModeConfig(name="vlash"), lat).H == 2  # default: the latency's H
    for bad in (-1, 1.5, True):
        with pytest.raises(ModeError, match="plan_horizon"):
            ModeConfig(name="vlash", plan_horizon=bad)


def test_sync_stamps_from_resume_and_cuts() -> None:
    mode = Mode(ModeConfig(name="sync", n_action_steps=8), PAPER_LATENCY)
    ts = mode.stamps(1.0, 16, t_resume=1.375)
    assert len(ts) == 8 and ts[0] == pytest.approx(1.375)


def test_anchors() -> None:
    buf, q = _window(), _running_queue()
    w = buf.window(1.2, 2)
    naive = Mode(ModeConfig(name="naive_async"), PAPER_LATENCY).build_input(w, q)
    assert naive.t_anchor == pytest.approx(1.0)
    assert naive.anchor_T_odom_tcp[0, 3] == pytest.approx(0.1)  # robot state in o(t)
    vl = Mode(ModeConfig(name="vlash"), PAPER_LATENCY).build_input(w, q)
    assert vl.t_anchor == pytest.approx(1.4)
    assert vl.anchor_T_odom_tcp[1, 3] == pytest.approx(1.4)  # s(t+H) from the running chunk
    assert vl.future is None and vl.guidance is None
    with pytest.raises(ModeError, match="true future"):
        Mode(ModeConfig(name="oracle"), PAPER_LATENCY).build_input(w, q)


def test_f2f_provider_extrapolates_constant_velocity_exactly() -> None:
    mode = Mode(ModeConfig(name="f2f"), PAPER_LATENCY, ConstantVelocityProvider())
    w = _window().window(1.2, mode.n_obs_steps)
    assert len(w) == 6
    inp = mode.build_input(w, _running_queue())
    np.testing.assert_allclose(
        inp.future.objects["carrot"][:3, 3], np.array([0.5, 0.0, 0.4]) + V * 1.4, atol=1e-12
    )
    np.testing.assert_allclose(inp.future.object_vel["carrot"][:3], V, atol=1e-12)


def test_rtc_soft_prefix_weights() -> None:
    w = soft_prefix_weights(16, 4, 12)
    np.testing.assert_array_equal(w[:4], 1.0)
    assert np.all(np.diff(w[4:12]) < 0) and 0 < w[11] < w[4] < 1
    np.testing.assert_array_equal(w[12:], 0.0)
    np.testing.assert_array_equal(soft_prefix_weights(8, 2, 0), 0.0)
    mode = Mode(ModeConfig(name="rtc"), PAPER_LATENCY)
    inp = mode.build_input(_window().window(1.2, 2), _running_queue())
    # the running chunk spans 0.6..2.1, the new one 1.0..2.5: 12 steps overlap
    np.testing.assert_allclose(inp.guidance.weights, w)
    np.testing.assert_allclose(inp.guidance.T_odom_tcp[:, 1, 3][:12], 1.0 + 0.1 * np.arange(12))


@pytest.fixture(scope="module")
def carrot():
    from legs_f2f.scenes.carrot_handover import CarrotHandoverConfig

    s = make_scene("carrot_handover", robot="gripper", config=CarrotHandoverConfig(timeout_s=3.0))
    yield s
    s.close()


def _input(variant_mode: str, w, future: FutureObservation | None) -> PolicyInput:
    mode = Mode(ModeConfig(name=variant_mode), PAPER_LATENCY, ConstantVelocityProvider())
    return mode.build_input(w, _running_queue(), future)


def test_planner_views_see_only_what_the_mode_gives(carrot) -> None:
    """stale / future_state plan from where the object was; extrapolated / oracle from where
    it will be."""
    carrot.reset(0)
    w = _window().window(1.2, 6)
    p_obs = np.array([0.5, 0.0, 0.4]) + V * 1.0
    for mode, expect in (
        ("naive_async", p_obs),
        ("mf_umi", p_obs),
        ("vlash", p_obs),
        ("f2f", p_obs + V * 0.4),
    ):
        pl = make_planner(carrot, mode)
        view = pl._view(_input(mode, w, None))
        np.testing.assert_allclose(view.target_pose()[:3, 3], expect, atol=1e-12)
    true = FutureObservation(
        t=1.4, source="true", objects={"carrot": np.eye(4)}, object_vel={"carrot": np.zeros(6)}
    )
    view = make_planner(carrot, "oracle")._view(_input("oracle", w, true))
    np.testing.assert_allclose(view.target_pose(), np.eye(4))
    with pytest.raises(AttributeError, match="view has no 'data'"):
        _ = view.data
    with pytest.raises(ValueError, match="unknown planner variant"):
        PrivilegedPlanner("carrot_handover", "clairvoyant")


def _curved_window(n: int = 6) -> ObservationBuffer:
    """Frames of an accelerating object whose recorded instantaneous velocity is a decoy."""
    buf = ObservationBuffer()
    for k in range(n):
        t = 0.5 + 0.1 * k
        T = np.eye(4)
        T[:3, 3] = [0.5 + 0.4 * t**2, -0.2 * t, 0.4]
        buf.push(
            Observation(
                t_capture=t,
                t_arrival=t + 0.125,
                T_odom_tcp=np.eye(4),
                gripper_width=0.08,
                objects={"carrot": T},
                object_vel={"carrot": np.r_[9.0, 9.0, 9.0, 0, 0, 0]},  # never to be read
            )
        )
    return buf


def test_stale_views_have_no_velocity_and_multi_frame_estimates_it(carrot) -> None:
    """o(t) is one image: stale and future_state see the object at rest; the multi-frame
    baseline's velocity is the finite difference of its frames, never the true velocity."""
    carrot.reset(0)
    w = _curved_window().window(2.0, 6)
    P = w.objects["carrot"][:, :3, 3]
    fd = (P[-1] - P[-2]) / (w.timestamps[-1] - w.timestamps[-2])  # n_fit = 2
    for mode in ("sync", "naive_async", "rtc", "vlash"):
        pl = make_planner(carrot, mode)
        view = pl._view(_input(mode, w, None))
        np.testing.assert_array_equal(view.target_velocity(), np.zeros(6))
        np.testing.assert_allclose(view.target_pose()[:3, 3], P[-1], atol=1e-12)
    pl = make_planner(carrot, "mf_umi")
    assert pl.variant == "multi_frame"
    view = pl._view(_input("mf_umi", w, None))
    np.testing.assert_allclose(view.target_velocity()[:3], fd, atol=1e-9)
    np.testing.assert_allclose(
        view.target_velocity(),
        ConstantVelocityProvider().velocity(w.timestamps, w.objects["carrot"]),
    )
    np.testing.assert_allclose(view.target_pose()[:3, 3], P[-1], atol=1e-12)  # stale pose
    assert view.time == pytest.approx(w.t)  # and anchored at t_obs
    # f2f: the same estimate, extrapolated to t+H
    view = make_planner(carrot, "f2f")._view(_input("f2f", w, None))
    np.testing.assert_allclose(view.target_velocity()[:3], fd, atol=1e-9)
    np.testing.assert_allclose(view.target_pose()[:3, 3], P[-1] + fd * 0.4, atol=1e-9)


def test_planner_maps_through_the_odom_it_is_given(carrot) -> None:
    """PolicyInput.T_odom_world: the view goes odom -> world and the plan world -> odom with
    one transform."""
    carrot.reset(0)
    w = _window().window(1.2, 2)
    T_ow = np.eye(4)
    T_ow[:3, 3] = [0.01, -0.02, 0.0]
    pl = make_planner(carrot, "naive_async")
    pl.reset(0)
    inp = dataclasses.replace(_input("naive_async", w, None), T_odom_world=T_ow)
    view = pl._view(inp)
    np.testing.assert_allclose(
        view.target_pose()[:3, 3], w.objects["carrot"][-1][:3, 3] - T_ow[:3, 3], atol=1e-12
    )
    world: list[np.ndarray] = []
    plan = pl.expert.plan

    def spy(view, t_anchor, anchor):  # the expert's world-frame plan, as it returned it
        out = plan(view, t_anchor, anchor)
        world.append(out[1])
        np.testing.assert_allclose(anchor, view.tcp_pose())
        np.testing.assert_allclose(anchor, np.linalg.inv(T_ow) @ inp.anchor_T_odom_tcp)
        return out

    pl.expert.plan = spy
    chunk = pl(inp)
    np.testing.assert_allclose(chunk.T_odom_tcp, (T_ow @ world[0])[: len(chunk)], atol=1e-12)


def test_naive_async_plans_to_the_observed_pose_of_a_moving_target() -> None:
    """On the moving banana the naive planner goes where the banana was seen (at rest); the
    multi-frame and f2f planners lead it by their estimated velocity."""
    s = make_scene("moving_banana", robot="gripper")
    try:
        s.reset(0)
        buf = ObservationBuffer()
        for _frame in range(6):  # let the platform move, one frame per 0.1 s
            for _ in range(50):
                s.step()
            T = s.target_pose()
            buf.push(
                Observation(
                    t_capture=s.time,
                    t_arrival=s.time + 0.125,
                    T_odom_tcp=s.tcp_pose(),
                    gripper_width=0.08,
                    objects={s.target: T},
                    object_vel={s.target: s.target_velocity()},
                )
            )
        w = buf.window(s.time + 0.2, 6)
        v_true = s.target_velocity()[:3]
        assert abs(v_true[1]) > 0.05  # the target really moves
        out = {}
        for mode in ("naive_async", "mf_umi"):
            pl = make_planner(s, mode)
            pl.reset(0)
            inp = _input(mode, w, None)
            view = pl._view(inp)
            pl(inp)  # starts the expert on this first view
            pl.expert.gaze.seen = True  # about where the plan goes, not when it may start
            out[mode] = (view.target_velocity()[1], pl(inp).T_odom_tcp[:, :3, 3])
        v_naive, plan_naive = out["naive_async"]
        v_mf, plan_mf = out["mf_umi"]
        assert v_naive == 0.0 and v_mf == pytest.approx(v_true[1], rel=0.2)
        # the naive plan's lateral target is the observed pose; the multi-frame one leads it
        y_obs = w.objects[s.target][-1][1, 3]
        assert abs(plan_naive[-1, 1] - y_obs) < abs(plan_mf[-1, 1] - y_obs)
    finally:
        s.close()


@pytest.mark.parametrize("mode_name", MODES)
def test_every_mode_end_to_end_gripper(carrot, mode_name: str) -> None:
    lat = PAPER_LATENCY
    mode = Mode(ModeConfig(name=mode_name), lat, make_provider(mode_name))
    res = AsyncRunner(carrot, make_planner(carrot, mode_name), mode, RunnerConfig(record=True)).run(
        0
    )
    st = res.stats
    assert st.chunks >= 3 and st.refused == 0
    assert np.all(np.isfinite(res.log_tcp))
    for now, ts in res.log_sent:  # the queue never played a stale action
        assert ts.min() >= now - 1e-9
    assert np.median(st.obs_age_s) == pytest.approx(0.125, abs=1e-9)  # Δo old
    if mode_name in ("naive_async", "mf_umi", "rtc"):
        assert st.actions_stale == 4 * st.chunks  # exactly H per chunk
    elif mode_name != "sync":
        assert st.actions_stale == 0
    if mode_name == "oracle":
        assert np.median(st.delay_s) == pytest.approx(0.4, abs=1e-9)
    else:
        assert np.median(st.delay_s) == pytest.approx(0.375, abs=1e-9)


def test_determinism_and_jitter(carrot) -> None:
    jit = parse_latency("0.125+-0.03,0.2+-0.05,0.05")
    mode = Mode(ModeConfig(name="vlash"), jit)
    run = AsyncRunner(carrot, make_planner(carrot, "vlash"), mode, RunnerConfig(record=True))
    a, b = run.run(1), run.run(1)
    np.testing.assert_array_equal(a.log_tcp, b.log_tcp)
    assert a.stats.delay_s == b.stats.delay_s
    assert np.std(a.stats.delay_s) > 0.005  # the jitter is real
    for now, ts in a.log_sent:
        assert ts.min() >= now - 1e-9
    c = run.run(2)
    assert not np.array_equal(a.log_tcp[:500], c.log_tcp[:500])


class _Slow:
    """A planner that really takes 30 ms per call (for the wall clock)."""

    def __init__(self, inner: PrivilegedPlanner) -> None:
        self.inner = inner

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, inp):
        time.sleep(0.03)
        return self.inner(inp)


def test_wall_clock_measures_inference(carrot) -> None:
    from legs_f2f.scenes.carrot_handover import CarrotHandoverConfig

    s = make_scene("carrot_handover", robot="gripper", config=CarrotHandoverConfig(timeout_s=1.0))
    try:
        mode = Mode(ModeConfig(name="naive_async"), PAPER_LATENCY)
        res = AsyncRunner(
            s, _Slow(make_planner(s, "naive_async")), mode, RunnerConfig(clock="wall")
        ).run(0)
        inf = res.stats.inference_s
        assert len(inf) >= 2 and 0.03 <= np.median(inf) < 1.0  # 30 ms sleep; slack for load
    finally:
        s.close()
    with pytest.raises(RunnerError, match="simulation clock"):
        AsyncRunner(
            carrot,
            make_planner(carrot, "oracle"),
            Mode(ModeConfig(name="oracle"), PAPER_LATENCY),
            RunnerConfig(clock="wall"),
        )


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_every_mode_end_to_end_robots(robot: str) -> None:
    name = "carrot_handover" if robot == "go2_saber" else "hammer_handover"
    scene = make_scene(name, robot=robot)
    scene = make_scene(name, robot=robot, config=dataclasses.replace(scene.config, timeout_s=1.5))
    try:
        for m in MODES:
            mode = Mode(ModeConfig(name=m), PAPER_LATENCY, make_provider(m))
            try:
                res = AsyncRunner(scene, make_planner(scene, m), mode).run(0)
            except DriverError as e:
                pytest.skip(f"{robot} cannot be driven yet: {e}")
            assert res.stats.chunks >= 2 and res.evaluation.failure != "unstable"
    finally:
        scene.close()


class _OdomSpy:
    """Wraps a planner; records each input's odom and observation time."""

    def __init__(self, inner: PrivilegedPlanner) -> None:
        self.inner = inner
        self.odoms: list[np.ndarray] = []
        self.seen: list[float] = []

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, inp: PolicyInput):
        self.odoms.append(np.array(inp.T_odom_world))
        self.seen.append(inp.obs.t if inp.future is None else inp.future.t)
        return self.inner(inp)


def test_runner_gives_the_planner_the_odom_of_the_capture_time(monkeypatch) -> None:
    """Go2: odom drifts; every planning call gets T_odom_world at its observation's capture
    time (the oracle's: t_obs + H·δt, its true observation's), not a value fixed at reset."""
    import legs_f2f.runtime.runner as runner_mod

    scene = make_scene("carrot_handover", robot="go2_saber")
    cfg = dataclasses.replace(scene.config, timeout_s=1.5)
    scene.close()
    scene = make_scene("carrot_handover", robot="go2_saber", config=cfg)
    drivers = []
    orig = runner_mod.make_driver

    def spy_driver(s):
        drivers.append(orig(s))
        return drivers[-1]

    monkeypatch.setattr(runner_mod, "make_driver", spy_driver)
    try:
        for m in ("naive_async", "oracle"):
            spy = _OdomSpy(make_planner(scene, m))
            mode = Mode(ModeConfig(name=m), PAPER_LATENCY, make_provider(m))
            try:
                AsyncRunner(scene, spy, mode).run(0)
            except DriverError as e:
                pytest.skip(f"go2_saber cannot be driven yet: {e}")
            assert len(spy.odoms) == len(spy.seen) >= 2
            for T, t_seen in zip(spy.odoms, spy.seen, strict=True):
                np.testing.assert_allclose(T, drivers[-1].T_odom_world_at(t_seen), atol=1e-12)
            assert not np.allclose(spy.odoms[0], spy.odoms[-1], atol=1e-6)  # drift is read
    finally:
        scene.close()
