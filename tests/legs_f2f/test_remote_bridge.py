"""legs_f2f.sim.bridge: the simulated Go2 + Saber on loopback DDS, driven by a DdsRobotLink
in this process (no controller): SDK2 semantics, the lockstep answer, the damping holds.
Needs the robot extra (skipped without it)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip(
    "unitree_sdk2py", reason="the robot extra (unitree-sdk2py-dimos) is not installed"
)

from legs_f2f.sim.backend import Simulation  # noqa: E402
from legs_f2f.sim.bridge import BridgeConfig, MujocoBridge  # noqa: E402
from legs_f2f.sim.composer import compose  # noqa: E402
from wbc.protocol import LowCmd  # noqa: E402
from wbc.robot_link_dds import DdsRobotLink  # noqa: E402
from wbc.robots import robot_spec  # noqa: E402

DOMAIN = 57


@pytest.fixture(scope="module")
def rig():
    spec = robot_spec("go2_saber")
    sim = Simulation(compose("go2_saber"))
    sim.reset(spec.nominal_q)
    bridge = MujocoBridge(sim, BridgeConfig(clock="lockstep", timeout_s=2.0, domain_id=DOMAIN))
    link = DdsRobotLink(spec.joint_names, iface="lo", domain_id=DOMAIN, feet=spec.feet)
    yield spec, sim, bridge, link
    bridge.close()
    sim.close()


def _answer(link: DdsRobotLink, cmd: LowCmd, timeout: float = 2.0) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        link.wait(0.01)
        if link.read() is not None:
            link.write(cmd)
            return True
    return False


def test_lockstep_applies_the_answer_with_sdk2_semantics(rig) -> None:
    import threading

    spec, sim, bridge, link = rig
    n = len(spec.joint_names)
    rng = np.random.default_rng(0)
    q_des = spec.nominal_q + rng.normal(0, 0.05, n)
    cmd = LowCmd(
        joint_names=spec.joint_names,
        q_des=q_des,
        dq_des=rng.normal(0, 0.1, n),
        kp=np.full(n, 20.0),
        kd=np.full(n, 0.5),
        tau_ff=rng.normal(0, 1.0, n),
    )
    th = threading.Thread(target=_answer, args=(link, cmd), daemon=True)
    th.start()
    assert bridge.exchange(), "no answer in lockstep"
    th.join(3.0)
    assert not bridge.holding and bridge.stats.answered == 1
    ls = sim.robot.read()
    sim.step(1)  # one physics step applies the command to the state just read
    f32 = lambda a: np.float32(a).astype(float)  # noqa: E731 - the wire carries float32
    expect = (
        f32(cmd.tau_ff)
        + f32(cmd.kp) * (f32(q_des) - ls.q)
        + f32(cmd.kd) * (f32(cmd.dq_des) - ls.dq)
    )
    lim = sim.robot.torque_limits
    np.testing.assert_allclose(sim.robot.read().tau, np.clip(expect, -lim, lim), atol=1e-9)


def test_lockstep_timeout_gives_the_damping_hold(rig) -> None:
    spec, sim, bridge, link = rig
    bridge.config = BridgeConfig(clock="lockstep", timeout_s=0.05, domain_id=DOMAIN)
    holds = bridge.stats.holds
    assert not bridge.exchange()  # nobody answers
    assert bridge.holding and bridge.stats.holds == holds + 1 and bridge.stats.timeouts >= 1
    ls = sim.robot.read()
    sim.step(1)
    kd = bridge.config.damping_kd * sim.robot.torque_limits
    np.testing.assert_allclose(
        sim.robot.read().tau,
        np.clip(-kd * ls.dq, -sim.robot.torque_limits, sim.robot.torque_limits),
        atol=1e-9,
    )


def test_realtime_holds_once_commands_stop(rig) -> None:
    spec, sim, bridge, link = rig
    bridge.config = BridgeConfig(clock="realtime", hold_after_s=0.05, domain_id=DOMAIN)
    z = np.zeros(len(spec.joint_names))
    cmd = LowCmd(
        joint_names=spec.joint_names, q_des=spec.nominal_q, dq_des=z, kp=z + 10, kd=z + 1, tau_ff=z
    )
    bridge.exchange()
    assert _answer(link, cmd)
    time.sleep(0.05)
    assert bridge.exchange() and not bridge.holding  # the fresh command is applied
    time.sleep(0.1)  # then nothing more comes
    assert not bridge.exchange() and bridge.holding


def test_the_bridge_carries_the_foot_forces(rig) -> None:
    """Each LowState carries the feet's contact forces (the Go2's foot_force, in newtons, the
    spec's foot order), as the in-process robot gives them."""
    import threading

    spec, sim, bridge, link = rig
    got = []

    def read_one() -> None:
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end and not got:
            link.wait(0.01)
            ls = link.read()
            if ls is not None:
                got.append(ls)
                link.write(LowCmd.zeros(spec.joint_names))

    th = threading.Thread(target=read_one, daemon=True)
    th.start()
    want = sim.robot.read().foot_force
    bridge.exchange()
    th.join(3.0)
    assert got, "no LowState over the bridge"
    ff = got[0].foot_force
    assert ff.shape == (len(spec.feet),)
    np.testing.assert_allclose(ff, want, atol=0.51)  # int16 newtons on the wire
