"""The MuJoCo robot bridge: a scene's simulated robot on the Go2's SDK2 DDS topics.

``python -m legs_f2f.sim.bridge --robot go2_saber --scene SCENE --dds-iface lo
[--clock realtime|lockstep] [--seed S] [--duration D]`` plays the robot the way Unitree's own
MuJoCo bridge does, so that ``python -m wbc.serve`` cannot tell it from the real Go2::

    every control period (2 ms of simulation):
        sim ─▶ LowState_ on rt/lowstate (+ the arm on rt/saber/lowstate), tick = t [ms]
        LowCmd_ on rt/lowcmd (+ rt/saber/lowcmd) ─▶ the simulated motors, SDK2 semantics
            tau = tau_ff + kp (q* − q) + kd (dq* − dq), clipped to the torque limits,
            applied at every physics step until the next command
        no command for ``hold_after_s`` (or, lockstep, none answering within ``timeout_s``):
            damping hold (kp = 0, kd = damping_kd · effort limit, no torque)

Two clocks:

- ``realtime``: the simulation keeps pace with the wall clock and applies the newest command
  it has (what a real robot does);
- ``lockstep``: after publishing each state the simulation waits for the command that answers
  it (a LowCmd whose ``reserve`` holds the state's tick), up to ``timeout_s`` of wall time.
  A run is then deterministic whatever the machine's speed, which the tests use.

:class:`MujocoBridge` is the part the policy-side driver (:mod:`legs_f2f.remote_driver`)
reuses in-process; this module's ``main`` runs it alone on a scene.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from legs_f2f.sim.backend import Simulation
from wbc.protocol import LowCmd
from wbc.robots import robot_spec

__all__ = ["BridgeConfig", "BridgeStats", "MujocoBridge", "main"]


@dataclass(frozen=True, kw_only=True)
class BridgeConfig:
    """Settings of :class:`MujocoBridge`.

    Attributes:
        clock: ``realtime`` or ``lockstep`` (see the module docstring).
        timeout_s: lockstep: longest wait for the answer to a state [s of wall time].
        hold_after_s: realtime: damping hold once no command came for this long [s].
        damping_kd: damping hold gain per N·m of effort limit [N·m·s/rad per N·m].
        iface: DDS network interface (``lo``: loopback).
        domain_id: DDS domain.
    """

    clock: Literal["realtime", "lockstep"] = "lockstep"
    timeout_s: float = 0.5
    hold_after_s: float = 0.05
    damping_kd: float = 0.05
    iface: str = "lo"
    domain_id: int = 0

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ValueError(f"clock must be 'realtime' or 'lockstep', got {self.clock!r}")
        for name in ("timeout_s", "hold_after_s", "damping_kd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"BridgeConfig.{name} must be finite and > 0, got {v!r}")


@dataclass
class BridgeStats:
    """Counters of a bridge.

    Attributes:
        states: LowStates published.
        answered: states answered in time by a command.
        timeouts: lockstep waits that ran out.
        holds: times the damping hold began.
        bad_commands: LowCmd samples refused (size, header or CRC).
    """

    states: int = 0
    answered: int = 0
    timeouts: int = 0
    holds: int = 0
    bad_commands: int = 0


class MujocoBridge:
    """A simulation's robot on the DDS topics.

    Args:
        sim: the simulation (its :class:`~legs_f2f.sim.backend.MujocoRobot` gets the commands).
        config: clock, timeouts and DDS settings.

    Raises:
        wbc.robot_link_dds.RobotLinkError: without the robot extra, or if the topics do not
            carry the robot's joints.
    """

    def __init__(self, sim: Simulation, config: BridgeConfig | None = None) -> None:
        from wbc.robot_link_dds import DdsRobotSide

        self.sim = sim
        self.config = BridgeConfig() if config is None else config
        self.names = tuple(sim.robot.joint_names)
        # The feet's contact forces go out as the Go2's foot_force (in newtons).
        self.side = DdsRobotSide(
            self.names,
            iface=self.config.iface,
            domain_id=self.config.domain_id,
            feet=robot_spec(sim.scene.embodiment).feet,
        )
        self.stats = BridgeStats()
        n = len(self.names)
        z = np.zeros(n)
        kd = self.config.damping_kd * sim.robot.torque_limits
        self._damping = LowCmd(joint_names=self.names, q_des=z, dq_des=z, kp=z, kd=kd, tau_ff=z)
        self.holding = True
        self._last_cmd = -math.inf  # [monotonic s] last command applied
        #: the tick of the last state published (None before the first)
        self.tick_ms_published: int | None = None
        self.sim.robot.write(self._damping)

    def tick_ms(self) -> int:
        """The LowState tick of the current simulation time [ms]."""
        return int(round(self.sim.time * 1000.0))

    def publish(self) -> int:
        """Publish the simulated robot's state now; its tick."""
        ls = self.sim.robot.read()
        tick = self.tick_ms()
        self.side.publish(
            tick, ls.q, ls.dq, ls.tau, ls.imu_quat, ls.gyro, ls.accel, foot_force=ls.foot_force
        )
        self.stats.states += 1
        self.tick_ms_published = tick
        return tick

    def _apply(self) -> None:
        s = self.side
        self.sim.robot.write(
            LowCmd(
                joint_names=self.names,
                q_des=s.q_des.copy(),
                dq_des=s.dq_des.copy(),
                kp=np.maximum(s.kp, 0.0),
                kd=np.maximum(s.kd, 0.0),
                tau_ff=s.tau_ff.copy(),
            )
        )
        self.holding = False
        self._last_cmd = time.monotonic()

    def _hold(self) -> None:
        if not self.holding:
            self.stats.holds += 1
        self.holding = True
        self.sim.robot.write(self._damping)

    def exchange(self) -> bool:
        """Publish the state, then apply the command for the coming control period.

        Returns:
            True if a command answering (lockstep) or fresh enough for (realtime) this state
            was applied; False if the damping hold is on.
        """
        tick = self.publish()
        s, cfg = self.side, self.config
        bad0 = s.bad_samples
        if cfg.clock == "lockstep":
            t_end = time.monotonic() + cfg.timeout_s
            answered = [False] * len(s.answered)
            while not all(answered):
                s.take()
                answered = [a == tick for a in s.answered]
                if all(answered):
                    break
                left = t_end - time.monotonic()
                if left <= 0:
                    break
                s.wait(min(left, 0.01))
            self.stats.bad_commands += s.bad_samples - bad0
            if all(answered):
                self.stats.answered += 1
                self._apply()
                return True
            self.stats.timeouts += 1
            self._hold()
            return False
        if s.take():
            self._apply()
        self.stats.bad_commands += s.bad_samples - bad0
        if time.monotonic() - self._last_cmd > cfg.hold_after_s:
            self._hold()
            return False
        self.stats.answered += 1
        return True

    def close(self) -> None:
        self.side.close()


def main(argv: list[str] | None = None) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from legs_f2f.scenes import SCENES

    ap = argparse.ArgumentParser(
        prog="python -m legs_f2f.sim.bridge", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--robot", default="go2_saber")
    ap.add_argument("--scene", default="carrot_handover", help=f"one of: {', '.join(SCENES)}")
    ap.add_argument("--dds-iface", default="lo")
    ap.add_argument("--dds-domain", type=int, default=0)
    ap.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"))
    ap.add_argument("--timeout", type=float, default=0.5, help="[s] lockstep wait for an answer")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None, help="[s] simulated time to run")
    args = ap.parse_args(argv)
    if args.scene not in SCENES:
        print(f"error: unknown scene {args.scene!r}; valid: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    cls = SCENES[args.scene]
    if args.robot not in cls.robots or args.robot == "gripper":
        print(f"error: scene {args.scene!r} has no robot {args.robot!r} to bridge", file=sys.stderr)
        return 2
    try:
        cfg = BridgeConfig(
            clock=args.clock,
            timeout_s=args.timeout,
            iface=args.dds_iface,
            domain_id=args.dds_domain,
        )
        scene = cls(robot=args.robot)
        scene.reset(args.seed)
        bridge = MujocoBridge(scene.sim, cfg)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    stop = [False]
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    dt = scene.config.sim.control_dt
    print(
        f"bridge: {args.scene}/{args.robot} on DDS {args.dds_iface} (domain {args.dds_domain}), "
        f"{args.clock} clock, control period {dt * 1e3:g} ms",
        flush=True,
    )
    t0 = time.monotonic()
    t_print = t0
    while not stop[0] and (args.duration is None or scene.time < args.duration):
        bridge.exchange()
        scene.step()
        now = time.monotonic()
        if args.clock == "realtime":
            lag = t0 + scene.time - now
            if lag > 0:
                time.sleep(lag)
        if now - t_print >= 1.0:
            st = bridge.stats
            print(
                f"t {scene.time:7.2f} s | states {st.states} answered {st.answered} "
                f"timeouts {st.timeouts} holds {st.holds} bad {st.bad_commands}"
                f"{' | DAMPING' if bridge.holding else ''}",
                flush=True,
            )
            t_print = now
    st = bridge.stats
    print(f"bridge stopped at t = {scene.time:.2f} s: {st}", flush=True)
    bridge.close()
    scene.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
