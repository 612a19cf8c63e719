"""Whole-body controller in closed loop with the MuJoCo backend (real QP, real estimator).

The failure paths are injected through a test double of the QP's solve call only
(``ctrl.qp.solve``); every closed-loop test runs the real PlaCo QP.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import compose
from wbc.controller import ChunkDeferred, ControllerConfig, WholeBodyController
from wbc.gripper import GripperConfig, GripperController
from wbc.messages import ChunkError, EEChunk
from wbc.polygon import project_into_polygon, shrink_polygon
from wbc.qp_tasks import QPResult
from wbc.robots import robot_spec
from wbc.se3 import mat_to_quat_batch, mat_to_rpy, rot_y, rotation_angle

DT = 0.002


class Rig:
    """A simulation, a controller and the truth, odom = world at start (no pose sensor)."""

    def __init__(self, robot: str, config: ControllerConfig | None = None) -> None:
        self.spec = robot_spec(robot)
        self.sim = Simulation(compose(robot))
        self.sim.reset(self.spec.nominal_q)
        tr = self.sim.truth()
        self.ctrl = WholeBodyController(self.spec, config, T_odom_base0=tr.T_world_base)
        self.T_home = tr.T_world_tcp.copy()
        self.base0 = tr.T_world_base.copy()
        self.feet = [self.sim.model.site(f).id for f in self.spec.feet]
        self.feet0 = self.feet_pos()
        self.seq = 0
        self.cmds = []

    def feet_pos(self) -> np.ndarray:
        return np.array([self.sim.data.site_xpos[i].copy() for i in self.feet]).reshape(-1, 3)

    def feet_drift(self) -> float:
        if not self.feet:
            return 0.0
        # Horizontal: the feet also settle ~3 mm into MuJoCo's soft floor at start.
        d = (self.feet_pos() - self.feet0)[:, :2]
        return float(np.max(np.linalg.norm(d, axis=1)))

    def send(self, T: np.ndarray, width: float = 0.06, horizon: float = 1.0) -> None:
        t = self.sim.time
        ts = t + np.arange(0.0, horizon + 1e-9, 0.05)
        pos = np.repeat(T[None, :3, 3], len(ts), axis=0)
        q = np.repeat(mat_to_quat_batch(T[None, :3, :3]), len(ts), axis=0)
        chunk = EEChunk.from_pos_quat(self.seq, ts, pos, q, np.full(len(ts), width))
        # A chunk deferred while the stance recovers (a safe reaction) is expected under
        # hostile targets; any other refusal (ChunkError) fails the test.
        with contextlib.suppress(ChunkDeferred):
            self.ctrl.add_chunk(chunk, t)
        self.seq += 1

    def run(self, seconds: float, target=None, check_torque: bool = True) -> None:
        """Run; ``target(t)`` (odom = world) is sent as a chunk every 0.1 s if given."""
        lim = self.spec.effort_limits
        n = int(round(seconds / DT))
        for k in range(n):
            if target is not None and k % 50 == 0:
                self.send(target(self.sim.time))
            ls = self.sim.robot.read()
            cmd = self.ctrl.step(ls)
            if check_torque:
                tau = cmd.torque(ls.q, ls.dq)
                assert np.all(np.abs(tau) <= lim + 1e-9), (np.abs(tau) - lim).max()
            self.sim.robot.write(cmd)
            self.sim.step()

    def tcp_err(self, T: np.ndarray) -> tuple[float, float]:
        tr = self.sim.truth().T_world_tcp
        return (
            float(np.linalg.norm(tr[:3, 3] - T[:3, 3])),
            math.degrees(rotation_angle(tr[:3, :3], T[:3, :3])),
        )


def _shift(T: np.ndarray, d) -> np.ndarray:
    T = T.copy()
    T[:3, 3] += np.asarray(d, float)
    return T


@pytest.fixture(scope="module")
def go2_rig_factory():
    return lambda cfg=None: Rig("go2_saber", cfg)


def test_stands_still_with_the_dynamic_qp(go2_rig_factory):
    rig = go2_rig_factory()
    rig.run(2.0)  # no chunk: the controller holds its start pose
    tr = rig.sim.truth()
    assert abs(tr.T_world_base[2, 3] - rig.base0[2, 3]) < 0.02
    assert rig.feet_drift() < 0.002
    assert rig.tcp_err(rig.T_home)[0] < 0.01
    s = rig.ctrl.stats
    assert s.qp_failures == 0 and s.errors == 0
    assert s.holds == 1  # the empty trajectory at start


def test_ee_tracks_a_step_and_feet_stay(go2_rig_factory):
    rig = go2_rig_factory()
    target = _shift(rig.T_home, [0.0, 0.05, 0.05])
    rig.run(
        1.5,
        target=lambda t: _shift(
            rig.T_home, [0.0, 0.05 * min(t / 0.5, 1.0), 0.05 * min(t / 0.5, 1.0)]
        ),
    )
    e_p, e_r = rig.tcp_err(target)
    assert e_p < 0.005 and e_r < 1.0
    assert rig.feet_drift() < 0.002
    assert rig.ctrl.stats.qp_failures == 0


def test_trunk_helps_reach_beyond_the_arm(go2_rig_factory):
    rig = go2_rig_factory()
    ctrl = rig.ctrl
    rig.run(0.05)
    c, _ = ctrl._reach
    # 0.2 m forward and 5 cm down: farther from the nominal shoulder than the arm reaches
    # without going singular (its full stretch), so the trunk has to lean or lower.
    target = _shift(rig.T_home, [0.2, 0.0, -0.05])
    assert np.linalg.norm(target[:3, 3] - c) > ctrl._reach_radius - 0.02
    ramp = lambda t: _shift(rig.T_home, [0.2 * min(t, 1.0), 0.0, -0.05 * min(t, 1.0)])  # noqa: E731
    rig.run(1.8, target=ramp)
    tr = rig.sim.truth()
    rpy0, rpy = mat_to_rpy(rig.base0[:3, :3]), mat_to_rpy(tr.T_world_base[:3, :3])
    trunk_move = np.linalg.norm(tr.T_world_base[:3, 3] - rig.base0[:3, 3])
    assert trunk_move > 0.015 or abs(rpy[1] - rpy0[1]) > math.radians(3.0)
    assert rig.tcp_err(target)[0] < 0.01
    assert rig.feet_drift() < 0.002
    assert ctrl.stats.qp_failures == 0


def test_safe_hold_on_qp_failure_then_recovers(go2_rig_factory):
    rig = go2_rig_factory()
    rig.run(0.3)
    real = rig.ctrl.qp.solve
    n_bad = 0

    def failing():
        nonlocal n_bad
        n_bad += 1
        if n_bad % 2:
            raise RuntimeError("injected")
        return QPResult(success=False, tau=np.full(18, np.nan), qdd=np.zeros(24))

    rig.ctrl.qp.solve = failing
    holds0 = rig.ctrl.stats.holds
    rig.run(0.2)
    assert rig.ctrl.stats.qp_failures == 100
    assert rig.ctrl.stats.holds == holds0 + 1  # one hold episode
    rig.ctrl.qp.solve = real
    rig.run(0.8)
    assert rig.ctrl.stats.qp_failures == 100
    assert abs(rig.sim.truth().T_world_base[2, 3] - rig.base0[2, 3]) < 0.03
    assert rig.tcp_err(rig.T_home)[0] < 0.02


def test_watchdog_and_refused_chunks(go2_rig_factory):
    cfg = ControllerConfig(watchdog_s=0.3)
    rig = go2_rig_factory(cfg)
    target = _shift(rig.T_home, [0.0, 0.0, 0.04])
    rig.send(target, horizon=0.2)
    bad = EEChunk.from_pos_quat(
        99,
        np.array([0.0, 1e-6]),
        np.zeros((2, 3)),
        np.tile([1.0, 0, 0, 0], (2, 1)),
        np.zeros(2),
    )
    with pytest.raises(ChunkError, match="chunk refused"):  # too close timestamps: counted
        rig.ctrl.add_chunk(bad, 0.0)
    with pytest.raises(ChunkError, match="chunk refused"):
        rig.ctrl.add_chunk("not a chunk", 0.0)  # type: ignore[arg-type]
    assert rig.ctrl.stats.refused_chunks == 2
    rig.run(1.0)
    s = rig.ctrl.stats
    assert s.watchdog_timeouts == 1 and s.qp_failures == 0
    # Held where the last target was: still there.
    assert rig.tcp_err(target)[0] < 0.01


def test_step_never_raises_on_garbage_state(go2_rig_factory):
    rig = go2_rig_factory()
    rig.run(0.1)
    ls = rig.sim.robot.read()
    from wbc.protocol import LowState

    bad = LowState(
        t=ls.t + DT,
        joint_names=ls.joint_names,
        q=np.full_like(ls.q, np.nan),
        dq=ls.dq,
        tau=ls.tau,
        imu_quat=ls.imu_quat,
        gyro=ls.gyro,
        accel=ls.accel,
    )
    cmd = rig.ctrl.step(bad)
    assert rig.ctrl.stats.errors == 1
    assert np.all(np.isfinite(cmd.tau_ff)) and np.all(np.isfinite(cmd.q_des))


def test_torque_limits_over_a_randomized_run(go2_rig_factory):
    rig = go2_rig_factory()
    rng = np.random.default_rng(3)
    targets = [_shift(rig.T_home, rng.uniform(-0.2, 0.2, 3)) for _ in range(5)]
    targets.insert(3, _shift(rig.T_home, [1.5, 0.0, 0.0]))  # far out of reach: clamped
    targets = [
        t
        @ np.block(
            [[rot_y(rng.uniform(-0.3, 0.3)), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]
        )
        for t in targets
    ]
    rig.run(1.8, target=lambda t: targets[min(int(t / 0.3), 5)])  # torque checked each tick
    assert rig.ctrl.stats.clamped > 0  # the far target was clamped
    assert rig.ctrl.stats.errors == 0


def test_kinematic_mode_tracks(go2_rig_factory):
    rig = go2_rig_factory(ControllerConfig(mode="kinematic"))
    target = _shift(rig.T_home, [0.0, -0.05, 0.05])
    rig.run(1.5, target=lambda t: target)  # a jump: the reference's speed bound smooths it
    e_p, e_r = rig.tcp_err(target)
    assert e_p < 0.004 and e_r < 0.5
    assert rig.feet_drift() < 0.003
    assert abs(rig.sim.truth().T_world_base[2, 3] - rig.base0[2, 3]) < 0.03
    assert rig.ctrl.stats.errors == 0 and rig.ctrl.stats.holds == 0


@pytest.mark.parametrize("mode", ["dynamic", "kinematic"])
def test_ur5e_tracks(mode):
    rig = Rig("ur5e", ControllerConfig(mode=mode))
    target = _shift(rig.T_home, [0.08, -0.05, 0.05])
    rig.run(1.2, target=lambda t: target)
    e_p, e_r = rig.tcp_err(target)
    assert e_p < 0.005 and e_r < 1.0
    if mode == "kinematic":
        assert e_p < 0.001 and e_r < 0.1
    assert rig.ctrl.stats.qp_failures == 0 and rig.ctrl.stats.errors == 0


def test_gripper_force_limit():
    g = GripperController(
        GripperConfig(kp=800.0, kd=8.0, force_limit=10.0),
        np.array([[0.0, 0.04], [0.0, 0.04]]),
        np.array([40.0, 40.0]),
    )
    q = np.array([0.02, 0.02])  # blocked by an object at 4 cm
    q_des, dq_des, kp, kd, ff = g.command(0.0, q, np.zeros(2))  # asked to close fully
    f = kp * (q_des - q) + kd * (dq_des - 0.0) + ff
    assert np.allclose(np.abs(f), 10.0)
    q_des, *_ = g.command(0.062, np.array([0.03, 0.03]), np.zeros(2))  # small error: exact
    assert np.allclose(q_des, 0.031)


def test_polygon_helpers():
    sq = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    assert project_into_polygon(0.5, 0.5, sq) == (0.5, 0.5, 0.0)
    x, y, d = project_into_polygon(2.0, 0.5, sq)
    assert (x, y) == (1.0, 0.5) and d == pytest.approx(1.0)
    small = shrink_polygon(sq, 0.1 * math.sqrt(2))
    assert small[0] == pytest.approx((0.1, 0.1))


def test_tracks_in_a_drifting_odom():
    """With the pose sensor's odom drifting (exaggerated), the EE is tracked in odom."""
    from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig

    spec = robot_spec("go2_saber")
    sim = Simulation(compose("go2_saber"))
    sim.reset(spec.nominal_q)
    sensor = PoseSensor(
        PoseSensorConfig(drift_pos_m_per_sqrt_s=0.03, drift_yaw_rad_per_sqrt_s=0.02),
        np.random.default_rng(1),
    )
    tr = sim.truth()
    T_odom_world0 = np.linalg.inv(sensor.T_world_odom(0.0))
    ctrl = WholeBodyController(spec, T_odom_base0=T_odom_world0 @ tr.T_world_base)
    target = _shift(T_odom_world0 @ tr.T_world_tcp, [0.0, 0.04, 0.04])
    q = mat_to_quat_batch(target[None, :3, :3])
    errs = []
    for k in range(1000):
        t = sim.time
        if k % 50 == 0:
            ts = t + np.arange(0.0, 1.0, 0.05)
            n = len(ts)
            ctrl.add_chunk(
                EEChunk.from_pos_quat(
                    k,
                    ts,
                    np.repeat(target[None, :3, 3], n, 0),
                    np.repeat(q, n, 0),
                    np.full(n, 0.06),
                ),
                t,
            )
        truth = sim.truth()
        cmd = ctrl.step(sim.robot.read(), sensor.poll(t, truth.T_world_base))
        sim.robot.write(cmd)
        sim.step()
        if k > 700:
            T_wo = sensor.T_world_odom(sim.time)
            truth = sim.truth()
            world_err = np.linalg.norm(truth.T_world_tcp[:3, 3] - (T_wo @ target)[:3, 3])
            # what the estimator gets wrong about the base, in odom
            T_ob_true = np.linalg.inv(T_wo) @ truth.T_world_base
            est_err = np.linalg.norm(ctrl.last_estimate.T_odom_base[:3, 3] - T_ob_true[:3, 3])
            odom_err = np.linalg.norm(ctrl.model.frame("tcp")[:3, 3] - target[:3, 3])
            errs.append((odom_err, world_err, est_err))
    drift = np.linalg.norm(sensor.T_world_odom(sim.time)[:3, 3] - sensor.T_world_odom(0.0)[:3, 3])
    assert drift > 0.01  # odom really moved away from the world
    assert ctrl.estimator.n_measurements_used > 0
    odom_err, world_err, est_err = np.mean(errs, axis=0)
    assert odom_err < 0.01  # tracked in the (estimated) drifting odom; corrections step it
    # In world, off by what the estimator has not caught up with of the drift, no more.
    assert world_err < est_err + 0.01
    assert ctrl.stats.qp_failures == 0


def test_go2_stays_standing_under_jumping_chunks():
    """Chunks that jump 0.2-0.3 m every 0.1 s (like naive async's stale replans), with the
    driver's stiff Go2 EE gains: balance (capture point, trunk bounds) wins over tracking."""
    from legs_f2f.wbc_driver import default_controller

    rig = Rig("go2_saber", default_controller("go2_saber"))
    rng = np.random.default_rng(0)
    lo, hi = np.array([-0.1, -0.3, -0.05]), np.array([0.15, 0.3, 0.45])
    off, targets = np.zeros(3), []
    while len(targets) < 30:
        d = rng.normal(size=3)
        d *= rng.uniform(0.2, 0.3) / np.linalg.norm(d)
        if np.all((off + d >= lo) & (off + d <= hi)):
            off = off + d
            targets.append(_shift(rig.T_home, off))
    lim = rig.spec.effort_limits
    min_z, max_tilt = math.inf, 0.0
    for k in range(1500):  # 3 s
        if k % 50 == 0:
            rig.send(targets[k // 50], horizon=0.3)
        ls = rig.sim.robot.read()
        cmd = rig.ctrl.step(ls)
        assert np.all(np.abs(cmd.torque(ls.q, ls.dq)) <= lim + 1e-9)
        rig.sim.robot.write(cmd)
        rig.sim.step()
        Tb = rig.sim.truth().T_world_base
        min_z = min(min_z, Tb[2, 3])
        max_tilt = max(max_tilt, math.degrees(math.acos(min(1.0, Tb[2, 2]))))
    assert min_z > 0.2 and max_tilt < 25.0, (min_z, max_tilt)  # fell (< 0.15 m) without the fix
    assert rig.ctrl.stats.qp_failures == 0 and rig.ctrl.stats.errors == 0
