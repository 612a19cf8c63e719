"""wbc.messages: EEChunk / RobotState validation and the msgpack wire codec."""

from __future__ import annotations

import pickle

import msgpack
import numpy as np
import pytest

from wbc import se3
from wbc.messages import (
    MAX_CHUNK_LEN,
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    ChunkError,
    EEChunk,
    MessageError,
    PoseReading,
    PoseReadingError,
    RobotState,
    RobotStateError,
    decode,
    encode,
)


def _chunk(n: int = 8, seq: int = 3, seed: int = 0) -> EEChunk:
    rng = np.random.default_rng(seed)
    ts = 1.25 + 0.1 * np.arange(n)
    pos = rng.normal(size=(n, 3))
    quat = se3.quat_normalize(rng.normal(size=(n, 4)))
    return EEChunk.from_pos_quat(seq, ts, pos, quat, rng.uniform(0.0, 0.08, size=n))


def _state(seed: int = 0) -> RobotState:
    rng = np.random.default_rng(seed)
    names = tuple(f"joint_{i}" for i in range(18))
    return RobotState(
        t=12.345678901234,
        T_odom_tcp=se3.make_T(se3.so3_exp(rng.normal(size=3)), rng.normal(size=3)),
        gripper_width=0.0421,
        T_odom_base=se3.make_T(se3.rot_z(0.3), np.array([0.1, -0.2, 0.3])),
        joint_names=names,
        q=rng.normal(size=len(names)),
    )


def _kwargs(c: EEChunk) -> dict:
    return {
        "seq": c.seq,
        "timestamps": np.array(c.timestamps),
        "T_odom_tcp": np.array(c.T_odom_tcp),
        "gripper_width": np.array(c.gripper_width),
    }


# ------------------------------------------------------------------------------ EEChunk


def test_from_pos_quat_builds_transforms() -> None:
    c = _chunk()
    assert len(c) == 8 and c.t_start == 1.25 and c.t_end == pytest.approx(1.95)
    for i in range(len(c)):
        np.testing.assert_array_equal(c.T_odom_tcp[i, 3], [0.0, 0.0, 0.0, 1.0])
    rng = np.random.default_rng(0)
    ts = 1.25 + 0.1 * np.arange(8)
    pos = rng.normal(size=(8, 3))
    quat = se3.quat_normalize(rng.normal(size=(8, 4)))
    np.testing.assert_array_equal(c.pos, pos)
    np.testing.assert_allclose(c.T_odom_tcp[:, :3, :3], se3.quat_to_mat(quat), atol=1e-15)
    np.testing.assert_array_equal(c.timestamps, ts)


def test_chunk_arrays_are_read_only_copies() -> None:
    ts = np.array([0.0, 0.1])
    c = EEChunk(seq=0, timestamps=ts, T_odom_tcp=np.stack([np.eye(4)] * 2), gripper_width=[0, 0])
    ts[0] = -5.0
    assert c.timestamps[0] == 0.0
    with pytest.raises(ValueError):
        c.timestamps[0] = 1.0
    assert c.gripper_width.dtype == np.float64


def test_single_point_chunk_is_valid() -> None:
    c = EEChunk(seq=0, timestamps=[1.0], T_odom_tcp=np.eye(4)[None], gripper_width=[0.0])
    assert len(c) == 1


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda k: k["timestamps"].__setitem__(2, np.nan), "timestamps has a non-finite"),
        (lambda k: k["T_odom_tcp"].__setitem__((1, 0, 3), np.inf), "T_odom_tcp has a non-finite"),
        (lambda k: k["gripper_width"].__setitem__(0, np.nan), "gripper_width has a non-finite"),
        (lambda k: k["timestamps"].__setitem__(3, k["timestamps"][2]), "strictly increasing"),
        (lambda k: k["timestamps"].__setitem__(3, 0.0), "strictly increasing"),
        (lambda k: k["T_odom_tcp"].__setitem__((2, 0, 0), 1.0 + 1e-4), "not a proper rotation"),
        (lambda k: k["T_odom_tcp"].__setitem__((2, slice(0, 3), 0), [-1.0, 0, 0]), "rotation"),
        (lambda k: k["T_odom_tcp"].__setitem__((4, 3, 0), 1e-3), "bottom row"),
        (lambda k: k["T_odom_tcp"].__setitem__((4, 3, 3), 2.0), "bottom row"),
        (lambda k: k["gripper_width"].__setitem__(5, -1e-6), "negative"),
        (lambda k: k.__setitem__("gripper_width", k["gripper_width"][:-1]), "gripper_width must"),
        (lambda k: k.__setitem__("T_odom_tcp", k["T_odom_tcp"][:-1]), "T_odom_tcp must"),
        (lambda k: k.__setitem__("T_odom_tcp", k["T_odom_tcp"][:, :3]), "T_odom_tcp must"),
        (lambda k: k.__setitem__("timestamps", k["timestamps"][None]), r"shape \(N,\)"),
        (lambda k: k.__setitem__("timestamps", "abc"), "not a numeric array"),
        (lambda k: k.__setitem__("seq", -1), "seq must be in"),
        (lambda k: k.__setitem__("seq", 1.0), "seq must be an int"),
        (lambda k: k.__setitem__("seq", True), "seq must be an int"),
    ],
)
def test_chunk_rejections(change, match: str) -> None:
    k = _kwargs(_chunk())
    EEChunk(**k)  # valid as is
    change(k)
    with pytest.raises(ChunkError, match=match):
        EEChunk(**k)


def test_reflection_is_rejected_even_though_orthonormal() -> None:
    k = _kwargs(_chunk())
    k["T_odom_tcp"][0, :3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ChunkError, match="det"):
        EEChunk(**k)


def test_rotation_tolerance() -> None:
    k = _kwargs(_chunk())
    k["T_odom_tcp"][0, :3, :3] *= 1.0 + 1e-8  # float rounding of a float32 network output
    EEChunk(**k)


def test_empty_and_oversized_chunks() -> None:
    with pytest.raises(ChunkError, match="empty"):
        EEChunk(seq=0, timestamps=np.zeros(0), T_odom_tcp=np.zeros((0, 4, 4)), gripper_width=[])
    n = MAX_CHUNK_LEN + 1
    with pytest.raises(ChunkError, match="MAX_CHUNK_LEN"):
        EEChunk(
            seq=0,
            timestamps=np.arange(n) * 0.01,
            T_odom_tcp=np.tile(np.eye(4), (n, 1, 1)),
            gripper_width=np.zeros(n),
        )
    _chunk(n=MAX_CHUNK_LEN)  # the maximum itself is fine


def test_from_pos_quat_rejections() -> None:
    ts, pos, quat, g = (
        np.arange(3) * 0.1,
        np.zeros((3, 3)),
        np.tile([1.0, 0, 0, 0], (3, 1)),
        [0] * 3,
    )
    EEChunk.from_pos_quat(0, ts, pos, quat, g)
    with pytest.raises(ChunkError, match="pos must have shape"):
        EEChunk.from_pos_quat(0, ts, pos[:2], quat, g)
    with pytest.raises(ChunkError, match="quat_wxyz must have shape"):
        EEChunk.from_pos_quat(0, ts, pos, quat[:, :3], g)
    with pytest.raises(ChunkError, match="norm"):
        EEChunk.from_pos_quat(0, ts, pos, quat * 1.1, g)
    with pytest.raises(ChunkError, match="norm"):
        EEChunk.from_pos_quat(0, ts, pos, np.zeros((3, 4)), g)
    with pytest.raises(ChunkError, match="non-finite"):
        EEChunk.from_pos_quat(0, ts, np.full((3, 3), np.nan), quat, g)
    with pytest.raises(ChunkError, match="empty"):
        EEChunk.from_pos_quat(0, np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)), [])
    # A quaternion off by float32 rounding is normalised, not refused.
    c = EEChunk.from_pos_quat(0, ts, pos, quat * (1.0 + 1e-6), g)
    np.testing.assert_allclose(c.T_odom_tcp[:, :3, :3], np.tile(np.eye(3), (3, 1, 1)), atol=1e-14)


# ---------------------------------------------------------------------------- RobotState


def test_robot_state_validation() -> None:
    s = _state()
    assert s.q.shape == (18,) and isinstance(s.t, float)
    good = {f: getattr(s, f) for f in ("t", "T_odom_tcp", "gripper_width", "T_odom_base", "q")}
    good["joint_names"] = s.joint_names
    cases = [
        ({"t": np.nan}, "not finite"),
        ({"t": "1"}, "must be a float"),
        ({"gripper_width": np.inf}, "not finite"),
        ({"q": np.zeros(17)}, "q must have shape"),
        ({"q": np.full(18, np.nan)}, "non-finite"),
        ({"T_odom_tcp": np.eye(3)}, r"shape \(4, 4\)"),
        ({"T_odom_base": 2.0 * np.eye(4)}, "bottom row"),
        ({"T_odom_base": se3.make_T(2.0 * np.eye(3))}, "not a proper rotation"),
        ({"joint_names": ("a",) * 18}, "not unique"),
        ({"joint_names": "abc"}, "tuple of str"),
        ({"joint_names": ("",) + s.joint_names[1:]}, "joint name"),
    ]
    for change, match in cases:
        with pytest.raises(RobotStateError, match=match):
            RobotState(**{**good, **change})


# ---------------------------------------------------------------------------------- codec


def test_chunk_round_trip_is_exact() -> None:
    for n in (1, 7, MAX_CHUNK_LEN):
        c = _chunk(n=n, seq=2**62 + 5)
        data = encode(c)
        assert isinstance(data, bytes) and len(data) <= MAX_MESSAGE_BYTES
        d = decode(data)
        assert isinstance(d, EEChunk) and d.seq == c.seq
        for name in ("timestamps", "T_odom_tcp", "gripper_width"):
            a, b = getattr(c, name), getattr(d, name)
            assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
            assert a.tobytes() == b.tobytes()  # bit-exact
        assert encode(d) == data


def test_robot_state_round_trip_is_exact() -> None:
    s = _state()
    d = decode(encode(s))
    assert isinstance(d, RobotState)
    assert d.t == s.t and d.gripper_width == s.gripper_width
    assert d.joint_names == s.joint_names
    for name in ("T_odom_tcp", "T_odom_base", "q"):
        assert getattr(d, name).tobytes() == getattr(s, name).tobytes()
    empty = RobotState(
        t=0.0, T_odom_tcp=np.eye(4), gripper_width=0.0, T_odom_base=np.eye(4),
        joint_names=(), q=np.zeros(0),
    )  # fmt: skip
    assert decode(encode(empty)).joint_names == ()


def test_pose_reading_round_trip_is_exact_and_validated() -> None:
    rng = np.random.default_rng(4)
    T = np.eye(4)
    T[:3, :3] = se3.so3_exp(rng.normal(size=3))
    T[:3, 3] = rng.normal(size=3)
    r = PoseReading(t_capture=1.5, T_odom_base=T)
    d = decode(encode(r))
    assert isinstance(d, PoseReading) and d.t_capture == 1.5
    assert d.T_odom_base.tobytes() == r.T_odom_base.tobytes()
    assert not d.T_odom_base.flags.writeable
    assert PoseReading(t_capture=2, T_odom_base=T).t_capture == 2.0  # an int time is a float
    bad_rot = T.copy()
    bad_rot[:3, :3] *= 1.01
    for kw, match in (
        ({"t_capture": float("nan")}, "not finite"),
        ({"t_capture": True}, "must be a float"),
        ({"T_odom_base": np.eye(3)}, "shape"),
        ({"T_odom_base": np.full((4, 4), np.inf)}, "finite"),
        ({"T_odom_base": bad_rot}, "rotation"),
    ):
        with pytest.raises(PoseReadingError, match=match):
            PoseReading(**{"t_capture": 0.0, "T_odom_base": T, **kw})
    # On the wire a malformed reading ends in the codec's own error.
    body = msgpack.unpackb(encode(r), raw=False)
    body["T_odom_base"]["data"] = np.full(16, np.nan).tobytes()
    with pytest.raises(MessageError, match="invalid PoseReading"):
        decode(msgpack.packb(body, use_bin_type=True))


def test_wire_layout() -> None:
    body = msgpack.unpackb(encode(_chunk(n=2)), raw=False)
    assert body["v"] == SCHEMA_VERSION and body["type"] == "EEChunk"
    assert body["T_odom_tcp"]["shape"] == [2, 4, 4]
    assert len(body["T_odom_tcp"]["data"]) == 2 * 16 * 8
    raw = np.frombuffer(body["timestamps"]["data"], dtype="<f8")
    np.testing.assert_array_equal(raw, [1.25, 1.35])


def test_encode_rejects_other_types() -> None:
    with pytest.raises(MessageError, match="cannot encode"):
        encode({"seq": 1})  # type: ignore[arg-type]


def _body(msg=None) -> dict:
    return msgpack.unpackb(encode(msg if msg is not None else _chunk()), raw=False)


def _pack(body) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def _mutated(fn) -> bytes:
    b = _body()
    fn(b)
    return _pack(b)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"", "empty"),
        (b"\xc1", "not a valid msgpack"),  # reserved byte
        (b"\x92\x01", "not a valid msgpack"),  # array of 2, one item: truncated
        (encode(_chunk())[:-7], "not a valid msgpack"),
        (encode(_chunk()) + b"\x00", "not a valid msgpack"),  # trailing bytes
        (b"\xde\xad\xbe\xef" * 8, "not a valid msgpack"),
        (_pack([1, 2, 3]), "must be a msgpack map"),
        (_pack({1: 2}), "not a valid msgpack"),  # int keys refused (strict_map_key)
        (_mutated(lambda b: b.pop("v")), "schema version"),
        (_mutated(lambda b: b.__setitem__("v", True)), "schema version"),
        (_mutated(lambda b: b.__setitem__("v", "1")), "schema version"),
        (_mutated(lambda b: b.__setitem__("v", SCHEMA_VERSION + 1)), "schema version 2"),
        (_mutated(lambda b: b.__setitem__("type", "LowCmd")), "unknown message type"),
        (_mutated(lambda b: b.pop("type")), "unknown message type"),
        (_mutated(lambda b: b.pop("seq")), r"missing fields \['seq'\]"),
        (_mutated(lambda b: b.__setitem__("extra", 1)), r"unknown fields \['extra'\]"),
        (_mutated(lambda b: b.__setitem__("seq", 1.5)), "seq must be an int"),
        (_mutated(lambda b: b.__setitem__("seq", -4)), "invalid EEChunk: seq"),
        (_mutated(lambda b: b.__setitem__("timestamps", [0.0, 1.0])), "must be a map"),
        (_mutated(lambda b: b["timestamps"].__setitem__("dtype", "<f4")), "must be a map"),
        (_mutated(lambda b: b["timestamps"].__setitem__("shape", [9])), "needs 72 B"),
        (_mutated(lambda b: b["timestamps"].__setitem__("shape", [-8])), "bad shape"),
        (_mutated(lambda b: b["timestamps"].__setitem__("shape", [8.0])), "bad shape"),
        (_mutated(lambda b: b["timestamps"].__setitem__("shape", 8)), "shape must be a list"),
        (_mutated(lambda b: b["timestamps"].__setitem__("shape", [1, 1, 1, 8])), "at most 3"),
        (_mutated(lambda b: b["timestamps"].__setitem__("data", "abc")), "data must be bytes"),
        (_mutated(lambda b: b["timestamps"].__setitem__("shape", [2, 4])), "invalid EEChunk"),
        (_mutated(lambda b: b["T_odom_tcp"].__setitem__("shape", [4, 8, 4])), "invalid EEChunk"),
        (
            _mutated(lambda b: b["timestamps"].__setitem__("data", np.full(8, np.nan).tobytes())),
            "invalid EEChunk: timestamps has a non-finite",
        ),
        (
            _mutated(lambda b: b["timestamps"].__setitem__("data", np.ones(8).tobytes())),
            "invalid EEChunk: timestamps must be strictly increasing",
        ),
        (
            _mutated(lambda b: b["T_odom_tcp"].__setitem__("data", np.ones(128).tobytes())),
            "invalid EEChunk: T_odom_tcp",
        ),
        (_pack(msgpack.ExtType(5, b"abc")), "extension type"),
        (_pack({"v": 1, "type": "EEChunk", "seq": msgpack.ExtType(1, b"")}), "extension type"),
        (pickle.dumps(_chunk()), "not a valid msgpack"),
    ],
)
def test_decode_rejections(data: bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode(data)


def test_decode_rejects_robot_state_mistakes() -> None:
    def bad(fn, match: str) -> None:
        b = _body(_state())
        fn(b)
        with pytest.raises(MessageError, match=match):
            decode(_pack(b))

    bad(lambda b: b.__setitem__("t", 1), "t must be a float")
    bad(lambda b: b.__setitem__("gripper_width", "0.1"), "gripper_width must be a float")
    bad(lambda b: b.__setitem__("joint_names", [1, 2]), "joint_names must be a list of str")
    bad(lambda b: b.__setitem__("joint_names", b["joint_names"][:-1]), "invalid RobotState: q")
    bad(lambda b: b.__setitem__("t", float("nan")), "invalid RobotState: t is not finite")


def test_size_limit() -> None:
    with pytest.raises(MessageError, match="more than"):
        decode(b"\x00" * (MAX_MESSAGE_BYTES + 1))
    huge = _pack({"v": 1, "type": "EEChunk", "pad": b"\x00" * (MAX_MESSAGE_BYTES + 10)})
    with pytest.raises(MessageError, match="more than"):
        decode(huge)
    with pytest.raises(MessageError, match="expected bytes"):
        decode("not bytes")  # type: ignore[arg-type]


def test_decode_accepts_bytearray_and_memoryview() -> None:
    data = encode(_chunk())
    assert decode(bytearray(data)).seq == 3
    assert decode(memoryview(data)).seq == 3


def test_random_garbage_never_escapes_as_another_error() -> None:
    rng = np.random.default_rng(0)
    good = encode(_chunk())
    for _ in range(300):
        data = bytearray(good)
        for i in rng.integers(0, len(data), size=int(rng.integers(1, 6))):
            data[i] = int(rng.integers(0, 256))
        try:
            decode(bytes(data))
        except MessageError:
            pass
