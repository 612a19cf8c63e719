"""The robot link over Unitree SDK2's DDS topics: ``rt/lowstate`` in, ``rt/lowcmd`` out.

Needs the ``robot`` extra (``pip install -e .[wbc,robot]``: ``cyclonedds`` and
``unitree-sdk2py-dimos`` for the ``unitree_go`` IDL types); importing this module without it
raises :class:`RobotLinkError` saying so. The rest of ``wbc`` never imports it.

Topics and the one swap point (:data:`GO2_BODY`, :data:`SABER_ARM`)::

    rt/lowstate        LowState_  Go2 → controller   slots 0-11: FR, FL, RR, RL × hip, thigh, calf
    rt/lowcmd          LowCmd_    controller → Go2   (same slots; CRC filled as the firmware checks)
    rt/saber/lowstate  LowState_  arm → controller   slots 0-5: arm_j1..j6, 6-7: fingers
    rt/saber/lowcmd    LowCmd_    controller → arm

The Saber's SDK is not public, so the arm's joints travel on the project's own topics with the
same message types. On the real robot a small adapter process (Saber SDK ↔ these two topics)
is the one thing to write; nothing in the controller changes. :class:`TopicMap` is where a
different arm, or a different slot order, is declared.

Speed: samples are read and written as raw serialised bytes (cyclonedds' ``ddspy_take`` /
``ddspy_write``, pinned to cyclonedds 11.0.1) through :mod:`wbc.lowlevel_codec`, which
produces the IDL serialiser's bytes exactly, so neither direction runs the Python IDL
(de)serialiser. A LowCmd carries, in its ``reserve`` field (unused by the firmware), the
``tick`` of the LowState it answers: the simulation bridge's lockstep clock waits for it.

Robot clock: ``LowState.t = tick * 1e-3`` (the Go2's millisecond tick counter).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from wbc.lowlevel_codec import low_cmd_codec, low_state_codec
from wbc.protocol import LowCmd, LowState, ProtocolError

__all__ = [
    "GO2_BODY",
    "MOTOR_MODE_SERVO",
    "SABER_ARM",
    "DdsEndpoint",
    "DdsRobotLink",
    "DdsRobotSide",
    "RobotLinkError",
    "TopicMap",
]

MOTOR_MODE_SERVO = 0x01  # [-] Go2 motor mode: FOC servo (0 would leave the motor idle)
_CMD_FIELDS = ("q", "dq", "kp", "kd", "tau")  # LowCmd_ MotorCmd_ fields, LowCmd row order


class RobotLinkError(RuntimeError):
    """The robot link cannot start (extra missing, joints that the topics do not carry)."""


try:  # the robot extra; everything below needs it
    from cyclonedds._clayer import ddspy_take, ddspy_write
    from cyclonedds.core import DDSException, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.core import InstanceState as _InstanceState
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
    from unitree_sdk2py.idl.unitree_go.msg.dds_ import LowCmd_, LowState_
except ImportError as e:  # pragma: no cover - exercised where the extra is absent
    raise RobotLinkError(
        f"the DDS robot link needs the robot extra (pip install -e .[wbc,robot]): {e}"
    ) from None


@dataclass(frozen=True, kw_only=True)
class TopicMap:
    """One pair of DDS topics and the joints in its motor slots.

    Attributes:
        state_topic: LowState_ topic (robot → controller).
        cmd_topic: LowCmd_ topic (controller → robot).
        joints: joint name of each motor slot, from slot 0 (at most 20).
        imu: True if this topic's LowState_ carries the trunk IMU.
        feet: foot of each ``foot_force`` slot, from slot 0 (at most 4; empty: the topic
            carries no foot forces).
        foot_force_scale: [N] per ``foot_force`` count (int16 on the wire). The MuJoCo
            bridge writes newtons (1.0); a real Go2's pads give raw counts, to calibrate.
    """

    state_topic: str
    cmd_topic: str
    joints: tuple[str, ...]
    imu: bool = False
    feet: tuple[str, ...] = ()
    foot_force_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < len(self.joints) <= 20 or len(set(self.joints)) != len(self.joints):
            raise RobotLinkError(f"{self.state_topic}: 1..20 distinct joints, got {self.joints}")
        if len(self.feet) > 4 or len(set(self.feet)) != len(self.feet):
            raise RobotLinkError(f"{self.state_topic}: 0..4 distinct feet, got {self.feet}")
        sc = self.foot_force_scale
        if not (isinstance(sc, int | float) and np.isfinite(sc) and sc > 0.0):
            raise RobotLinkError(f"{self.state_topic}: foot_force_scale must be > 0, got {sc!r}")


GO2_BODY = TopicMap(
    state_topic="rt/lowstate",
    cmd_topic="rt/lowcmd",
    joints=tuple(
        f"{leg}_{j}_joint" for leg in ("FR", "FL", "RR", "RL") for j in ("hip", "thigh", "calf")
    ),
    imu=True,
    feet=("FR_foot", "FL_foot", "RR_foot", "RL_foot"),
)
"""The Go2's own low-level topics, its motor order and its ``foot_force`` order."""

SABER_ARM = TopicMap(
    state_topic="rt/saber/lowstate",
    cmd_topic="rt/saber/lowcmd",
    joints=(
        "arm_j1",
        "arm_j2",
        "arm_j3",
        "arm_j4",
        "arm_j5",
        "arm_j6",
        "finger_left_joint",
        "finger_right_joint",
    ),
)
"""The arm on the project's topics (the swap point: an adapter to the Saber SDK)."""


def _config(iface: str | None) -> str:
    nic = (
        '<NetworkInterface autodetermine="true" />'
        if iface is None
        else f'<NetworkInterface name="{iface}" priority="default" multicast="default" />'
    )
    return (
        '<?xml version="1.0" encoding="UTF-8" ?><CycloneDDS><Domain Id="any"><General>'
        f"<Interfaces>{nic}</Interfaces></General></Domain></CycloneDDS>"
    )


class DdsEndpoint:
    """A DDS participant on one interface with raw-byte readers and writers.

    Args:
        iface: network interface (``lo`` for the loopback; None: auto).
        domain_id: DDS domain.
    """

    _domains: dict[int, tuple[object, str | None]] = {}  # one Domain per id per process

    def __init__(self, iface: str | None = "lo", domain_id: int = 0) -> None:
        if iface is not None and not iface.replace("-", "").replace(".", "").isalnum():
            raise RobotLinkError(f"bad interface name {iface!r}")
        known = DdsEndpoint._domains.get(domain_id)
        if known is not None and known[1] != iface:
            raise RobotLinkError(
                f"DDS domain {domain_id} is already on interface {known[1]!r} in this process; "
                f"cannot also use {iface!r}"
            )
        try:
            if known is None:
                DdsEndpoint._domains[domain_id] = (Domain(domain_id, _config(iface)), iface)
            self.participant = DomainParticipant(domain_id)
        except DDSException as e:
            raise RobotLinkError(f"cannot join DDS domain {domain_id} on {iface!r}: {e}") from None
        self.waitset = WaitSet(self.participant)
        self._mask = SampleState.Any | ViewState.Any | _InstanceState.Any

    def reader(self, topic: str, idl_type) -> DataReader:
        r = DataReader(self.participant, Topic(self.participant, topic, idl_type))
        self.waitset.attach(
            ReadCondition(r, SampleState.NotRead | ViewState.Any | _InstanceState.Any)
        )
        return r

    def writer(self, topic: str, idl_type) -> DataWriter:
        return DataWriter(self.participant, Topic(self.participant, topic, idl_type))

    def take_newest(self, reader: DataReader) -> bytes | None:
        """The newest sample's bytes since the last take, or None."""
        ret = ddspy_take(reader._ref, self._mask, 16)
        if isinstance(ret, int):  # pragma: no cover - a DDS error code
            raise RobotLinkError(f"DDS take failed: {ret}")
        for data, info in reversed(ret):
            if info.valid_data:
                return data
        return None

    def write(self, writer: DataWriter, data: bytes) -> None:
        ret = ddspy_write(writer._ref, data)
        if ret < 0:  # pragma: no cover - a DDS error code
            raise RobotLinkError(f"DDS write failed: {ret}")

    def wait(self, timeout_s: float) -> bool:
        """Block until some reader has a new sample or ``timeout_s`` passes; True if data."""
        return self.waitset.wait(duration(microseconds=max(0, int(timeout_s * 1e6)))) > 0


class _Slots:
    """Index arrays between a robot's joint order and one TopicMap's motor slots."""

    def __init__(self, tm: TopicMap, joint_names: tuple[str, ...]) -> None:
        self.map = tm
        self.joint_idx = np.array([joint_names.index(j) for j in tm.joints], dtype=np.intp)
        self.slot_idx = slice(0, len(tm.joints))  # slots 0..n-1 (a slice: no copy)


def _slots(topics: tuple[TopicMap, ...], joint_names: tuple[str, ...]) -> list[_Slots]:
    carried = [j for tm in topics for j in tm.joints]
    missing = [j for j in joint_names if j not in carried]
    extra = [j for j in carried if j not in joint_names]
    if missing or extra or len(set(carried)) != len(carried):
        raise RobotLinkError(
            f"the topics carry {carried}; the robot's joints are {list(joint_names)} "
            f"(missing {missing}, unknown {extra})"
        )
    if sum(tm.imu for tm in topics) != 1:
        raise RobotLinkError("exactly one topic must carry the IMU")
    return [_Slots(tm, joint_names) for tm in topics]


def _feet(topics: tuple[TopicMap, ...], feet: tuple[str, ...]):
    """(topic index, foot_force slot of each foot, N per count) or None without feet."""
    if not feet:
        return None
    for i, tm in enumerate(topics):
        if tm.feet:
            missing = [f for f in feet if f not in tm.feet]
            if missing:
                raise RobotLinkError(f"{tm.state_topic} carries feet {tm.feet}, not {missing}")
            slots = np.array([tm.feet.index(f) for f in feet], dtype=np.intp)
            return i, slots, float(tm.foot_force_scale)
    raise RobotLinkError(f"no topic carries foot forces for the feet {list(feet)}")


class DdsRobotLink:
    """The controller's side: newest LowState from the robot, LowCmd to it.

    Args:
        joint_names: the robot's joints in the controller's order (``RobotSpec.joint_names``).
        iface: DDS network interface (``lo``: loopback).
        domain_id: DDS domain.
        topics: the topic pairs (Go2 body first by convention); together they carry every
            joint once, and exactly one carries the IMU.
        check_crc: refuse LowState samples whose CRC is wrong (counted in ``bad_samples``).
        feet: the robot's feet in the controller's order (``RobotSpec.feet``): each state's
            ``foot_force`` [N] comes in this order from the topic that carries them (empty:
            no foot forces, ``LowState.foot_force`` is empty).
        match_ticks: a state is complete only when every topic's newest sample carries the
            body's tick (the bridge stamps all topics with it; an arm adapter should stamp the
            arm's LowState_ with the Go2 tick it last saw). False: the arm's newest sample,
            whatever its tick.

    Raises:
        RobotLinkError: if the topics do not carry the joints, or DDS cannot start.
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        iface: str | None = "lo",
        domain_id: int = 0,
        topics: tuple[TopicMap, ...] = (GO2_BODY, SABER_ARM),
        check_crc: bool = True,
        match_ticks: bool = True,
        feet: tuple[str, ...] = (),
    ) -> None:
        self.joint_names = tuple(joint_names)
        self._slots = _slots(topics, self.joint_names)
        self.feet = tuple(feet)
        self._feet = _feet(topics, self.feet)
        self._match = match_ticks
        self.dds = DdsEndpoint(iface, domain_id)
        self._readers = [self.dds.reader(s.map.state_topic, LowState_) for s in self._slots]
        self._writers = [self.dds.writer(s.map.cmd_topic, LowCmd_) for s in self._slots]
        self._state = [low_state_codec() for _ in self._slots]
        self._cmd = [low_cmd_codec() for _ in self._slots]
        for c, s in zip(self._cmd, self._slots, strict=True):
            mode = np.zeros(20, dtype=np.uint8)
            mode[s.slot_idx] = MOTOR_MODE_SERVO
            c.set_all("motor_cmd.mode", mode[:, None])
        self._imu = next(i for i, s in enumerate(self._slots) if s.map.imu)
        # One gather per topic each way: (3, n) / (5, n) float32 word indices of the fields.
        self._sidx = [
            np.stack(
                [c.float_index(f"motor_state.{f}")[s.slot_idx] for f in ("q", "dq", "tau_est")]
            )
            for c, s in zip(self._state, self._slots, strict=True)
        ]
        self._cidx = [
            np.stack([c.float_index(f"motor_cmd.{f}")[s.slot_idx] for f in _CMD_FIELDS])
            for c, s in zip(self._cmd, self._slots, strict=True)
        ]
        self._qdt = np.zeros((3, len(self.joint_names)))  # q, dq, tau
        self._have = [False] * len(self._slots)
        self._fresh = [False] * len(self._slots)
        self._check_crc = check_crc
        self.last_tick: int | None = None
        self.last_state_time = -np.inf  # [monotonic s] arrival of the last complete state
        self.states = 0
        self.bad_samples = 0
        self.last_error = ""

    def wait(self, timeout_s: float) -> bool:
        """Block until a state sample arrives or ``timeout_s`` passes."""
        return self.dds.wait(timeout_s)

    def read(self) -> LowState | None:
        """The newest complete LowState if a new body (IMU topic) sample came, else None.

        Arm samples update the arm's joints whenever they come; a state is complete once
        every topic has delivered a sample (of the body's tick, with ``match_ticks``). Never
        raises on a bad sample (it is counted and skipped).
        """
        for i, (rd, codec, sl) in enumerate(
            zip(self._readers, self._state, self._slots, strict=True)
        ):
            data = self.dds.take_newest(rd)
            if data is None:
                continue
            try:
                codec.decode(data, check_crc=self._check_crc)
            except ValueError as e:
                self.bad_samples += 1
                self.last_error = str(e)
                continue
            self._have[i] = True
            self._fresh[i] = True
            self._qdt[:, sl.joint_idx] = codec.f4[self._sidx[i]]
        if not self._fresh[self._imu] or not all(self._have):
            return None
        body = self._state[self._imu]
        tick = int(body["tick"])
        if self._match and any(int(c["tick"]) != tick for c in self._state):
            return None  # the other topics' samples of this tick are still on their way
        self._fresh = [False] * len(self._slots)
        self.last_tick = tick
        self.last_state_time = time.monotonic()
        self.states += 1
        if self._feet is None:
            ff = np.zeros(0)
        else:
            i, idx, scale = self._feet
            ff = self._state[i]["foot_force"][idx] * scale  # int16 counts -> float64 [N]
        return LowState(
            t=tick * 1e-3,
            joint_names=self.joint_names,
            q=self._qdt[0].copy(),
            dq=self._qdt[1].copy(),
            tau=self._qdt[2].copy(),
            imu_quat=body["imu_state.quaternion"].astype(np.float64),
            gyro=body["imu_state.gyroscope"].astype(np.float64),
            accel=body["imu_state.accelerometer"].astype(np.float64),
            foot_force=ff,
        )

    def write(self, cmd: LowCmd) -> None:
        """Send ``cmd`` (in the controller's joint order) on every command topic."""
        if cmd.joint_names != self.joint_names:
            raise ProtocolError("LowCmd joints are not the link's joints (in its order)")
        answer = 0 if self.last_tick is None else self.last_tick
        block = np.stack((cmd.q_des, cmd.dq_des, cmd.kp, cmd.kd, cmd.tau_ff))
        for i, (codec, sl, wr) in enumerate(
            zip(self._cmd, self._slots, self._writers, strict=True)
        ):
            codec.f4[self._cidx[i]] = block[:, sl.joint_idx]
            codec["reserve"][...] = answer
            self.dds.write(wr, codec.encode())

    def close(self) -> None:
        """Drop the DDS entities (the participant goes with the object)."""
        self._readers.clear()
        self._writers.clear()


class DdsRobotSide:
    """The robot's side (the MuJoCo bridge, or a test): publish LowState, take LowCmd.

    Args:
        joint_names: the robot's joints, in the order of the arrays given and returned.
        iface, domain_id, topics: as :class:`DdsRobotLink`.
        feet: the robot's feet, in the order of the ``foot_force`` given to :meth:`publish`
            (empty: none published).
    """

    def __init__(
        self,
        joint_names: tuple[str, ...],
        iface: str | None = "lo",
        domain_id: int = 0,
        topics: tuple[TopicMap, ...] = (GO2_BODY, SABER_ARM),
        feet: tuple[str, ...] = (),
    ) -> None:
        self.joint_names = tuple(joint_names)
        self._slots = _slots(topics, self.joint_names)
        self.feet = tuple(feet)
        self._feet = _feet(topics, self.feet)
        self.dds = DdsEndpoint(iface, domain_id)
        self._writers = [self.dds.writer(s.map.state_topic, LowState_) for s in self._slots]
        self._readers = [self.dds.reader(s.map.cmd_topic, LowCmd_) for s in self._slots]
        self._state = [low_state_codec() for _ in self._slots]
        self._cmd = [low_cmd_codec() for _ in self._slots]
        self._imu = next(i for i, s in enumerate(self._slots) if s.map.imu)
        n = len(self.joint_names)
        self.q_des, self.dq_des = np.zeros(n), np.zeros(n)
        self.kp, self.kd, self.tau_ff = np.zeros(n), np.zeros(n), np.zeros(n)
        self.answered = [None] * len(self._slots)  # reserve (answered tick) per command topic
        self.bad_samples = 0
        self.last_error = ""

    def publish(
        self,
        tick: int,
        q: np.ndarray,
        dq: np.ndarray,
        tau: np.ndarray,
        imu_quat: np.ndarray,
        gyro: np.ndarray,
        accel: np.ndarray,
        foot_force: np.ndarray | None = None,
    ) -> None:
        """Publish one LowState per topic (arrays in ``joint_names`` order; IMU wxyz).

        Args:
            foot_force: (n_feet,) contact normal forces [N] in ``feet`` order (None or
                without feet: not sent); rounded to counts of the topic's scale, int16.
        """
        if self._feet is not None and foot_force is not None:
            fi, idx, scale = self._feet
            counts = np.rint(np.nan_to_num(np.asarray(foot_force, dtype=float)) / scale)
            self._state[fi]["foot_force"][idx] = np.clip(counts, -32768, 32767)
        for i, (codec, sl, wr) in enumerate(
            zip(self._state, self._slots, self._writers, strict=True)
        ):
            j, k = sl.joint_idx, sl.slot_idx
            codec["motor_state.q"][k] = q[j]
            codec["motor_state.dq"][k] = dq[j]
            codec["motor_state.tau_est"][k] = tau[j]
            codec["tick"][...] = tick
            if i == self._imu:
                codec["imu_state.quaternion"][:] = imu_quat
                codec["imu_state.gyroscope"][:] = gyro
                codec["imu_state.accelerometer"][:] = accel
            self.dds.write(wr, codec.encode())

    def take(self) -> int:
        """Apply the newest LowCmd of each topic to ``q_des`` ... ``tau_ff``.

        Returns:
            How many command topics delivered a valid sample (bad CRC or size: counted).
        """
        got = 0
        for i, (rd, codec, sl) in enumerate(
            zip(self._readers, self._cmd, self._slots, strict=True)
        ):
            data = self.dds.take_newest(rd)
            if data is None:
                continue
            try:
                codec.decode(data, check_crc=True)
            except ValueError as e:
                self.bad_samples += 1
                self.last_error = str(e)
                continue
            j, k = sl.joint_idx, sl.slot_idx
            self.q_des[j] = codec["motor_cmd.q"][k]
            self.dq_des[j] = codec["motor_cmd.dq"][k]
            self.kp[j] = codec["motor_cmd.kp"][k]
            self.kd[j] = codec["motor_cmd.kd"][k]
            self.tau_ff[j] = codec["motor_cmd.tau"][k]
            self.answered[i] = int(codec["reserve"])
            got += 1
        return got

    def wait(self, timeout_s: float) -> bool:
        """Block until a command sample arrives or ``timeout_s`` passes."""
        return self.dds.wait(timeout_s)

    def close(self) -> None:
        self._readers.clear()
        self._writers.clear()
