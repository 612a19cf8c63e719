"""wbc.lowlevel_codec: byte for byte the IDL serialiser's LowCmd_ / LowState_, the firmware CRC,
and the DDS robot link on the loopback (needs the robot extra; skipped without it)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from wbc.lowlevel_codec import (
    CodecError,
    crc32_words,
    low_cmd_codec,
    low_state_codec,
)

sdk = pytest.importorskip(
    "unitree_sdk2py", reason="the robot extra (unitree-sdk2py-dimos) is not installed"
)
from unitree_sdk2py.idl.unitree_go.msg.dds_ import LowCmd_, LowState_  # noqa: E402
from unitree_sdk2py.utils.crc import CRC  # noqa: E402


def _f32(rng, n=None) -> float | list[float]:
    x = rng.normal(size=n) * 10
    return [float(v) for v in np.float32(x)] if n else float(np.float32(x))


def _random_cmd(rng) -> LowCmd_:
    from unitree_sdk2py.idl.default import unitree_go_msg_dds__LowCmd_

    m = unitree_go_msg_dds__LowCmd_()
    m.head = [int(v) for v in rng.integers(0, 256, 2)]
    m.level_flag, m.frame_reserve = (int(v) for v in rng.integers(0, 256, 2))
    m.sn = [int(v) for v in rng.integers(0, 2**32, 2)]
    m.version = [int(v) for v in rng.integers(0, 2**32, 2)]
    m.bandwidth = int(rng.integers(0, 2**16))
    for mc in m.motor_cmd:
        mc.mode = int(rng.integers(0, 256))
        mc.q, mc.dq, mc.tau, mc.kp, mc.kd = _f32(rng, 5)
        mc.reserve = [int(v) for v in rng.integers(0, 2**32, 3)]
    m.bms_cmd.off = int(rng.integers(0, 256))
    m.wireless_remote = [int(v) for v in rng.integers(0, 256, 40)]
    m.led = [int(v) for v in rng.integers(0, 256, 12)]
    m.fan = [int(v) for v in rng.integers(0, 256, 2)]
    m.gpio = int(rng.integers(0, 256))
    m.reserve = int(rng.integers(0, 2**32))
    return m


def _random_state(rng) -> LowState_:
    from unitree_sdk2py.idl.default import unitree_go_msg_dds__LowState_

    m = unitree_go_msg_dds__LowState_()
    m.head = [0xFE, 0xEF]
    m.imu_state.quaternion = _f32(rng, 4)
    m.imu_state.gyroscope = _f32(rng, 3)
    m.imu_state.accelerometer = _f32(rng, 3)
    m.imu_state.rpy = _f32(rng, 3)
    m.imu_state.temperature = int(rng.integers(0, 128))
    for ms in m.motor_state:
        ms.mode = int(rng.integers(0, 256))
        ms.q, ms.dq, ms.ddq, ms.tau_est, ms.q_raw, ms.dq_raw, ms.ddq_raw = _f32(rng, 7)
        ms.temperature = int(rng.integers(0, 128))
        ms.lost = int(rng.integers(0, 2**32))
    m.bms_state.current = int(rng.integers(-(2**31), 2**31))
    m.bms_state.cell_vol = [int(v) for v in rng.integers(0, 2**16, 15)]
    m.foot_force = [int(v) for v in rng.integers(-(2**15), 2**15, 4)]
    m.tick = int(rng.integers(0, 2**32))
    m.wireless_remote = [int(v) for v in rng.integers(0, 256, 40)]
    m.power_v = _f32(rng)
    m.fan_frequency = [int(v) for v in rng.integers(0, 2**15, 4)]
    return m


def _fill_cmd(codec, m) -> None:
    for k in ("head", "sn", "version", "wireless_remote", "led", "fan"):
        codec[k][:] = getattr(m, k)
    for k in ("level_flag", "frame_reserve", "bandwidth", "gpio", "reserve"):
        codec[k][...] = getattr(m, k)
    codec.set_all("motor_cmd.mode", np.array([[mc.mode] for mc in m.motor_cmd]))
    for f in ("q", "dq", "tau", "kp", "kd"):
        codec[f"motor_cmd.{f}"][:] = [getattr(mc, f) for mc in m.motor_cmd]
    codec["motor_cmd.reserve"][:] = [mc.reserve for mc in m.motor_cmd]
    codec["bms_cmd.off"][...] = m.bms_cmd.off


@pytest.mark.parametrize("seed", range(5))
def test_low_cmd_bytes_and_crc_match_the_sdk(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = _random_cmd(rng)
    m.crc = CRC().Crc(m)  # the SDK's CRC (its compiled crc32_core)
    codec = low_cmd_codec()
    _fill_cmd(codec, m)
    mine = codec.encode()
    assert int(codec["crc"]) == m.crc
    assert mine == m.serialize()
    # And back: the SDK's bytes decode into the same fields.
    back = low_cmd_codec()
    back.decode(m.serialize(), check_crc=True)
    np.testing.assert_array_equal(back["motor_cmd.q"], np.float32([mc.q for mc in m.motor_cmd]))
    assert [int(v) for v in back.get_all("motor_cmd.mode")[:, 0]] == [mc.mode for mc in m.motor_cmd]


@pytest.mark.parametrize("seed", range(5))
def test_low_state_decodes_the_sdk_bytes(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    m = _random_state(rng)
    m.crc = CRC().Crc(m)
    codec = low_state_codec()
    codec.decode(m.serialize(), check_crc=True)
    assert int(codec["tick"]) == m.tick
    np.testing.assert_array_equal(codec["imu_state.quaternion"], np.float32(m.imu_state.quaternion))
    for f in ("q", "dq", "tau_est"):
        np.testing.assert_array_equal(
            codec[f"motor_state.{f}"], np.float32([getattr(ms, f) for ms in m.motor_state])
        )
    assert codec.encode() == m.serialize()  # re-encoding gives the same bytes, CRC included
    assert LowState_.deserialize(codec.encode()).tick == m.tick


def test_crc_against_the_firmware_routine() -> None:
    rng = np.random.default_rng(0)

    def crc_ref(words: np.ndarray) -> int:  # the firmware's crc32_core, bit by bit
        crc, poly = 0xFFFFFFFF, 0x04C11DB7
        for w in words.tolist():
            xbit = 1 << 31
            for _ in range(32):
                crc = (
                    ((crc << 1) ^ poly) & 0xFFFFFFFF
                    if crc & 0x80000000
                    else (crc << 1) & 0xFFFFFFFF
                )
                if w & xbit:
                    crc ^= poly
                xbit >>= 1
        return crc

    for n in (1, 2, 7, 202):
        w = rng.integers(0, 2**32, n, dtype=np.uint64).astype("<u4")
        assert crc32_words(w.tobytes()) == crc_ref(w)


def test_decode_refuses_wrong_size_header_and_crc() -> None:
    codec = low_state_codec()
    good = low_state_codec().encode()
    with pytest.raises(CodecError, match="expected 1180"):
        codec.decode(good[:-4])
    with pytest.raises(CodecError, match="little-endian CDR"):
        codec.decode(b"\x00\x00" + good[2:])
    bad = bytearray(good)
    bad[100] ^= 0xFF
    with pytest.raises(CodecError, match="CRC"):
        codec.decode(bytes(bad), check_crc=True)


def test_codec_is_much_faster_than_the_idl_serialiser() -> None:
    """CPU time of the thread, best of five blocks each (preemption is not the codec's)."""
    rng = np.random.default_rng(1)
    m = _random_cmd(rng)
    codec = low_cmd_codec()
    q = np.float32(rng.normal(size=20))
    n = 300

    def mine_block() -> float:
        t0 = time.thread_time()
        for _ in range(n):
            codec["motor_cmd.q"][:] = q
            codec.encode()
        return (time.thread_time() - t0) / n

    def sdk_block() -> float:
        t0 = time.thread_time()
        for _ in range(n // 10):
            m.crc = CRC().Crc(m)
            m.serialize()
        return (time.thread_time() - t0) / (n // 10)

    mine = min(mine_block() for _ in range(5))
    sdk_s = min(sdk_block() for _ in range(5))
    assert mine < 100e-6, f"encode + CRC {mine * 1e6:.0f} us"
    assert mine < sdk_s / 5, f"{mine * 1e6:.0f} us vs the SDK's {sdk_s * 1e6:.0f} us"


def test_dds_link_round_trip_on_loopback() -> None:
    from wbc.protocol import LowCmd
    from wbc.robot_link_dds import DdsRobotLink, DdsRobotSide
    from wbc.robots import robot_spec

    names = robot_spec("go2_saber").joint_names
    ctl = DdsRobotLink(names, iface="lo", domain_id=59)
    rob = DdsRobotSide(names, iface="lo", domain_id=59)
    q = np.linspace(-1, 1, len(names))
    state = None
    t_end = time.monotonic() + 5.0
    while state is None and time.monotonic() < t_end:  # discovery takes a moment
        rob.publish(
            1234, q, 2 * q, 3 * q, np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, 9.8])
        )
        ctl.wait(0.05)
        state = ctl.read()
    assert state is not None, "no LowState over loopback DDS"
    assert state.t == pytest.approx(1.234)
    np.testing.assert_allclose(state.q, q, atol=1e-6)  # float32 on the wire
    np.testing.assert_allclose(state.tau, 3 * q, atol=1e-6)
    cmd = LowCmd(
        joint_names=names, q_des=q, dq_des=-q, kp=np.full(20, 5.0), kd=np.ones(20), tau_ff=q / 2
    )
    ctl.write(cmd)
    got = 0
    t_end = time.monotonic() + 2.0
    while got < 2 and time.monotonic() < t_end:
        rob.wait(0.05)
        got += rob.take()
    assert got == 2 and rob.answered == [1234, 1234]
    np.testing.assert_allclose(rob.tau_ff, q / 2, atol=1e-6)
    np.testing.assert_allclose(rob.kp, 5.0)
    assert ctl.bad_samples == 0 and rob.bad_samples == 0


def test_dds_link_carries_foot_forces_in_the_spec_order() -> None:
    from wbc.robot_link_dds import GO2_BODY, DdsRobotLink, DdsRobotSide, RobotLinkError
    from wbc.robots import robot_spec

    spec = robot_spec("go2_saber")
    names, feet = spec.joint_names, spec.feet
    ctl = DdsRobotLink(names, iface="lo", domain_id=58, feet=feet)
    rob = DdsRobotSide(names, iface="lo", domain_id=58, feet=feet)
    force = np.array([10.4, 20.6, 0.2, 99.5])  # [N] in spec.feet order
    q = np.zeros(len(names))
    state = None
    t_end = time.monotonic() + 5.0
    while state is None and time.monotonic() < t_end:
        rob.publish(7, q, q, q, np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), force)
        ctl.wait(0.05)
        state = ctl.read()
    assert state is not None, "no LowState over loopback DDS"
    np.testing.assert_array_equal(state.foot_force, np.rint(force))
    # On the wire, the Go2's slot order (FR, FL, RR, RL).
    wire = rob._state[0]["foot_force"]
    assert [int(wire[GO2_BODY.feet.index(f)]) for f in feet] == [10, 21, 0, 100]
    # Without feet, no forces; feet the topics do not carry are refused.
    assert DdsRobotLink(names, iface="lo", domain_id=58)._feet is None
    with pytest.raises(RobotLinkError, match="feet"):
        DdsRobotLink(names, iface="lo", domain_id=58, feet=("paw",))
