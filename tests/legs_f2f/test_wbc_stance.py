"""The stance in closed loop (MuJoCo + the real QP): slip and contact-loss detection, the
stance that follows the feet, a hostile chunk stream kept up for 30 s, and the counters firing
exactly when something was limited."""

from __future__ import annotations

import contextlib
import logging
import math

import numpy as np
import pytest

from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import compose
from legs_f2f.wbc_bench import COUNTERS, ReferenceGenerator, run_bench
from wbc.controller import ChunkDeferred, ControllerConfig, WholeBodyController
from wbc.messages import EEChunk
from wbc.robots import robot_spec
from wbc.se3 import mat_to_quat_batch

DT = 0.002
LIMIT_COUNTERS = tuple(c for c in COUNTERS if c not in ("holds", "relatches"))


@pytest.fixture(autouse=True)
def _quiet_stance_log():
    logging.getLogger("wbc.slip").setLevel(logging.ERROR)
    yield
    logging.getLogger("wbc.slip").setLevel(logging.NOTSET)


class Rig:
    """Simulation + controller, odom = world at start (no pose sensor)."""

    def __init__(self, mode: str = "dynamic") -> None:
        self.spec = robot_spec("go2_saber")
        self.sim = Simulation(compose("go2_saber"))
        self.sim.reset(self.spec.nominal_q)
        tr = self.sim.truth()
        cfg = ControllerConfig(mode=mode)
        self.ctrl = WholeBodyController(self.spec, cfg, T_odom_base0=tr.T_world_base)
        self.T_home = tr.T_world_tcp.copy()
        self.sites = [self.sim.model.site(f).id for f in self.spec.feet]
        self.force: tuple[int, np.ndarray, float, float] | None = None  # body, f, t0, t1
        self.sim.add_pre_step_hook(self._hook)
        self.seq = 0

    def _hook(self, s) -> None:
        s.data.xfrc_applied[:] = 0.0
        if self.force is not None:
            b, f, t0, t1 = self.force
            if t0 <= s.data.time < t1:
                s.data.xfrc_applied[b, :3] = f

    def feet(self) -> np.ndarray:
        return np.array([self.sim.data.site_xpos[i].copy() for i in self.sites])

    def push_foot(self, body: str, f, t0: float, dur: float) -> None:
        self.force = (self.sim.model.body(body).id, np.asarray(f, float), t0, t0 + dur)

    def send(self, T: np.ndarray) -> None:
        t = self.sim.time
        ts = t + np.arange(16) * 0.02
        q = np.repeat(mat_to_quat_batch(T[None, :3, :3]), 16, axis=0)
        pos = np.repeat(T[None, :3, 3], 16, axis=0)
        chunk = EEChunk.from_pos_quat(self.seq, ts, pos, q, np.full(16, 0.06))
        with contextlib.suppress(ChunkDeferred):  # a safe reaction holds: counted
            self.ctrl.add_chunk(chunk, t)
        self.seq += 1

    def run(self, seconds: float, target=None) -> None:
        lim = self.spec.effort_limits
        for k in range(int(round(seconds / DT))):
            if k % 50 == 0:
                self.send(self.T_home if target is None else target(self.sim.time))
            ls = self.sim.robot.read()
            cmd = self.ctrl.step(ls)
            assert np.all(np.abs(cmd.torque(ls.q, ls.dq)) <= lim + 1e-9)  # limits never exceeded
            self.sim.robot.write(cmd)
            self.sim.step()

    def standing(self) -> bool:
        Tb = self.sim.truth().T_world_base
        return Tb[2, 3] > 0.2 and Tb[2, 2] > math.cos(math.radians(30.0))


def _limits_fired(stats) -> dict:
    return {c: getattr(stats, c) for c in LIMIT_COUNTERS if getattr(stats, c)}


def test_standing_robot_reports_no_slip_and_no_limit():
    rig = Rig()
    rig.run(2.0)
    st = rig.ctrl.stats
    assert _limits_fired(st) == {}, st
    assert st.relatches == 0 and st.max_slip_mm < 2.0
    assert rig.ctrl.last_slip.contact.all()


def test_dragged_foot_is_detected_and_the_stance_follows_it():
    rig = Rig()
    rig.run(0.5)
    assert rig.ctrl.stats.slip_warnings == 0
    poly0 = [tuple(p) for p in rig.ctrl.qp.support]
    fl0 = np.array(rig.ctrl.qp.feet_xy[0])
    rig.push_foot("FL_calf", [0.0, 60.0, 0.0], t0=rig.sim.time, dur=0.2)  # drag FL sideways
    rig.run(1.5)
    st = rig.ctrl.stats
    moved = rig.feet()[0, :2] - fl0
    assert np.linalg.norm(moved) > 0.015  # the foot did slide (truth)
    assert st.slip_warnings >= 1 and st.slip_reactions >= 1 and st.max_slip_mm > 10.0
    assert st.relatches >= 1
    fl1 = np.array(rig.ctrl.qp.feet_xy[0])
    # The polygon followed the foot: its FL vertex is where the foot now stands (odom = world
    # up to the estimator's drift, a few mm), not where it was latched.
    assert np.linalg.norm(fl1 - fl0) > 0.01
    assert np.linalg.norm(fl1 - rig.feet()[0, :2]) < 0.01
    assert [tuple(p) for p in rig.ctrl.qp.support] != poly0
    assert rig.standing() and st.qp_failures == 0


def test_lifted_foot_is_a_contact_loss_and_the_ee_yields():
    rig = Rig()
    rig.run(0.5)
    rig.push_foot("RR_calf", [0.0, 0.0, 90.0], t0=rig.sim.time, dur=0.15)
    rig.run(1.0)
    st = rig.ctrl.stats
    assert st.contact_loss_ticks > 0 and st.ee_yield_ticks > 0
    assert rig.standing()


def test_the_slip_monitor_runs_in_the_kinematic_mode_too():
    rig = Rig(mode="kinematic")
    rig.run(0.5)
    st = rig.ctrl.stats
    assert st.slip_warnings == 0 and st.slip_reactions == 0 and st.contact_loss_ticks == 0
    assert rig.ctrl.last_slip is not None and rig.ctrl.last_slip.contact.all()
    rig.push_foot("FL_calf", [0.0, 60.0, 0.0], t0=rig.sim.time, dur=0.2)  # drag FL sideways
    rig.run(1.5)
    st = rig.ctrl.stats
    assert st.slip_warnings >= 1 and st.max_slip_mm > 6.0
    assert rig.standing() and st.errors == 0


def test_a_far_target_is_clamped_and_a_jump_is_shaped():
    rig = Rig()
    far = rig.T_home.copy()
    far[:3, 3] += [2.0, 0.0, 0.0]
    rig.run(0.2)
    assert rig.ctrl.stats.clamped == 0 and rig.ctrl.stats.shaped == 0
    rig.run(0.3, target=lambda t: far)
    st = rig.ctrl.stats
    assert st.clamped > 0 and st.shaped > 0
    assert rig.standing()


def test_hostile_lateral_reversals_for_30_s_without_a_fall():
    rig = Rig()
    ref = ReferenceGenerator(rig.T_home, classic=False, push=False, hostile=True, hostile_s=30.0)
    assert ref.segments[0].name == "lateral_reversal"
    feet0 = rig.feet()
    slip = 0.0
    seq = 0
    lim = rig.spec.effort_limits
    for k in range(int(round(31.0 / DT))):
        t = rig.sim.time
        if k % 50 == 0:
            with contextlib.suppress(ChunkDeferred):  # a safe reaction holds: counted
                rig.ctrl.add_chunk(ref.chunk(seq, t), t)
            seq += 1
        ls = rig.sim.robot.read()
        cmd = rig.ctrl.step(ls)
        assert np.all(np.abs(cmd.torque(ls.q, ls.dq)) <= lim + 1e-9)
        rig.sim.robot.write(cmd)
        rig.sim.step()
        if k % 250 == 0:
            slip = max(slip, float(np.max(np.linalg.norm((rig.feet() - feet0)[:, :2], axis=1))))
            assert rig.standing(), f"fell at {t:.2f} s"
    st = rig.ctrl.stats
    assert st.qp_failures == 0 and st.errors == 0
    assert st.shaped > 0  # the reversals asked for more than the stance carries
    assert slip < 0.010, f"a foot slid {1e3 * slip:.1f} mm"


def test_bench_counters_are_zero_on_smooth_segments_and_fire_on_hostile_ones():
    res = run_bench(
        "go2_saber", scale=0.1, suite="all", hostile_segments=("lateral_reversal", "seams")
    )
    segs = res["segments"]
    for name in ("hold", "figure8", "approach"):
        fired = {c: v for c, v in segs[name]["counters"].items() if c in LIMIT_COUNTERS and v}
        assert fired == {}, (name, fired)
        assert segs[name]["torque_saturation_ticks"] == 0
    # The step's jump is shaped, and counted in the step (from JUMP_LEAD before it), not in
    # the hold whose last chunks reach into it.
    assert segs["step"]["counters"]["shaped"] > 0
    assert segs["lateral_reversal"]["counters"]["shaped"] > 0
    assert segs["seams"]["counters"]["shaped"] > 0
    for name, seg in segs.items():
        assert not seg["fell"], name
        # The push slides the feet ~9-10 mm in MuJoCo's soft contacts (100 N for 0.1 s, the
        # controller's part is the recovery); every commanded segment stays under 10 mm.
        assert seg["max_foot_slip_mm"] < (12.0 if name == "push" else 10.0), (name, seg)
