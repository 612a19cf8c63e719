"""wbc.messages.decode under a hostile client: every input ends in the message or in
MessageError, within a few milliseconds, with an error text of bounded length.

Timing bounds are on the thread's CPU time (preemption by other processes on a shared
machine is not the codec's cost) and carry a wide margin (the promise is "a few ms" on a
quiet core): each decode below must cost less than ``DECODE_BOUND_S``. The properties do not
shrink a failing example: a failure is reported as found, at once, rather than after minutes
of shrinking on a machine that may be slow.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from wbc import se3
from wbc.messages import (
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    EEChunk,
    MessageError,
    PoseReading,
    RobotState,
    decode,
    encode,
)
from wbc.wire_fuzz import KINDS, hostile_messages

DECODE_BOUND_S = 0.025  # [s of CPU] worst decode of any hostile input (goal: a few ms; x5)
MAX_ERROR_TEXT = 600  # [characters] longest error text a hostile message may cause

FUZZ = settings(
    derandomize=True,
    deadline=None,
    max_examples=200,
    phases=(Phase.explicit, Phase.reuse, Phase.generate),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _chunk(n: int = 8, seed: int = 0) -> EEChunk:
    rng = np.random.default_rng(seed)
    ts = 0.5 + 0.1 * np.arange(n)
    quat = se3.quat_normalize(rng.normal(size=(n, 4)))
    return EEChunk.from_pos_quat(
        seed, ts, rng.normal(size=(n, 3)), quat, rng.uniform(0, 0.08, size=n)
    )


def _state(seed: int = 0) -> RobotState:
    rng = np.random.default_rng(seed)
    names = tuple(f"j{i}" for i in range(20))
    return RobotState(
        t=1.0 + seed,
        T_odom_tcp=se3.make_T(se3.so3_exp(rng.normal(size=3)), rng.normal(size=3)),
        gripper_width=0.04,
        T_odom_base=np.eye(4),
        joint_names=names,
        q=rng.normal(size=len(names)),
    )


GOOD = [
    encode(_chunk(8, 0)),
    encode(_chunk(256, 1)),
    encode(_state(0)),
    encode(PoseReading(t_capture=0.5, T_odom_base=_state(1).T_odom_tcp)),
]


def _decode_once(data) -> tuple[object, float]:
    t0 = time.thread_time()
    try:
        out: object = decode(data)
    except MessageError as e:
        out = e
    return out, time.thread_time() - t0


def _decode_timed(data) -> tuple[object, float]:
    """(message or MessageError, CPU seconds); anything else escapes and fails the test.

    A decode slower than the bound is timed twice more and the fastest kept (a cache or a
    page fault can cost one sample); a decode that is really slow stays slow.
    """
    out, dt = _decode_once(data)
    for _ in range(2):
        if dt < DECODE_BOUND_S:
            break
        dt = min(dt, _decode_once(data)[1])
    return out, dt


def _refused(data) -> MessageError:
    out, dt = _decode_timed(data)
    assert isinstance(out, MessageError), f"decoded a hostile message: {out!r}"
    assert dt < DECODE_BOUND_S, f"refusal took {dt * 1e3:.1f} ms"
    assert len(str(out)) <= MAX_ERROR_TEXT, f"error text of {len(str(out))} characters"
    return out


# --------------------------------------------------------------- the findings


def test_type_tag_that_is_a_list_or_a_map_is_a_message_error() -> None:
    for tag in ([1, 2], {"EEChunk": 1}, [["EEChunk"]]):
        body = msgpack.unpackb(GOOD[0], raw=False)
        body["type"] = tag
        e = _refused(msgpack.packb(body, use_bin_type=True))
        assert "type" in str(e)


def test_size_cap_counts_bytes_not_items() -> None:
    # 8 x the cap in bytes but 1/8 of it in items: refused on nbytes.
    view = memoryview(bytearray(MAX_MESSAGE_BYTES + 8)).cast("Q")
    assert len(view) < MAX_MESSAGE_BYTES < view.nbytes
    assert "more than" in str(_refused(view))
    # A cast view of a valid message still decodes (it is the same bytes).
    padded = GOOD[0] + bytes(-len(GOOD[0]) % 8)
    assert isinstance(_decode_timed(memoryview(bytearray(padded)).cast("Q")[:])[0], MessageError)
    assert decode(memoryview(GOOD[0])).seq == 0


def test_a_mebibyte_of_empty_arrays_is_refused_fast() -> None:
    n = MAX_MESSAGE_BYTES - 8
    _refused(b"\xdd" + n.to_bytes(4, "big") + b"\x90" * n)  # one array of ~1M empty arrays
    _refused(b"\x91" * n + b"\x90")  # ~1M levels deep
    body = b"\x82\xa1v\x01\xa4type" + b"\xdd" + (n - 20).to_bytes(4, "big") + b"\x90" * (n - 20)
    _refused(body)  # the same inside a field


def test_many_unknown_keys_are_refused_fast_with_a_short_text() -> None:
    body = {"v": SCHEMA_VERSION, "type": "EEChunk", **{f"{i:x}": 0 for i in range(157_000)}}
    data = msgpack.packb(body, use_bin_type=True)
    assert len(data) <= MAX_MESSAGE_BYTES
    _refused(data)
    body = msgpack.unpackb(GOOD[0], raw=False)
    body["k" * 400] = 1  # one unknown key, very long
    e = _refused(msgpack.packb(body, use_bin_type=True))
    assert "unknown fields" in str(e)


def test_duplicate_keys_are_refused() -> None:
    raw = bytearray(GOOD[0])
    assert raw[0] == 0x86  # fixmap of 6 fields: v, type, seq, timestamps, T_odom_tcp, gripper
    dup = bytes([0x87]) + bytes(raw[1:]) + msgpack.packb("seq") + msgpack.packb(1)
    assert "twice" in str(_refused(dup))


# ------------------------------------------------------------------------- properties


@FUZZ
@given(st.binary(min_size=0, max_size=4096))
def test_random_bytes_end_in_the_codec_error(data: bytes) -> None:
    out, dt = _decode_timed(data)
    assert isinstance(out, MessageError | EEChunk | RobotState | PoseReading)
    assert dt < DECODE_BOUND_S


_leaf = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=64)
)
_tree = st.recursive(
    _leaf,
    lambda kids: (
        st.lists(kids, max_size=6) | st.dictionaries(st.text(max_size=8), kids, max_size=6)
    ),
    max_leaves=40,
)


@FUZZ
@given(_tree)
def test_any_msgpack_value_ends_in_the_codec_error(value) -> None:
    out, dt = _decode_timed(msgpack.packb(value, use_bin_type=True))
    assert isinstance(out, MessageError)
    assert dt < DECODE_BOUND_S


@FUZZ
@given(st.sampled_from(range(len(GOOD))), st.data())
def test_a_valid_message_with_one_field_replaced(i: int, data) -> None:
    body = msgpack.unpackb(GOOD[i], raw=False)
    key = data.draw(st.sampled_from(sorted(body)))
    body[key] = data.draw(_tree)
    out, dt = _decode_timed(msgpack.packb(body, use_bin_type=True))
    assert isinstance(out, MessageError | EEChunk | RobotState | PoseReading)
    assert dt < DECODE_BOUND_S


@FUZZ
@given(st.sampled_from(range(len(GOOD))), st.data())
def test_truncated_or_flipped_valid_messages(i: int, data) -> None:
    good = GOOD[i]
    cut = data.draw(st.integers(min_value=0, max_value=len(good) - 1))
    assert isinstance(_decode_timed(good[:cut])[0], MessageError)
    b = bytearray(good)
    for _ in range(data.draw(st.integers(min_value=1, max_value=6))):
        b[data.draw(st.integers(min_value=0, max_value=len(b) - 1))] = data.draw(
            st.integers(min_value=0, max_value=255)
        )
    out, dt = _decode_timed(bytes(b))
    assert isinstance(out, MessageError | EEChunk | RobotState | PoseReading)
    assert dt < DECODE_BOUND_S


@FUZZ
@given(st.integers(min_value=1, max_value=256), st.integers(min_value=0, max_value=2**32))
def test_valid_chunks_round_trip_exactly(n: int, seed: int) -> None:
    c = _chunk(n, seed)
    d = decode(encode(c))
    assert d.seq == c.seq
    np.testing.assert_array_equal(d.T_odom_tcp, c.T_odom_tcp)
    np.testing.assert_array_equal(d.timestamps, c.timestamps)


@pytest.mark.parametrize("kind", KINDS)
def test_every_hostile_kind_is_refused_in_time(kind: str) -> None:
    rng = np.random.default_rng(7)
    worst = 0.0
    for _, data in hostile_messages(rng, 40, GOOD, kinds=(kind,)):
        out, dt = _decode_timed(data)
        worst = max(worst, dt)
        assert isinstance(out, MessageError | EEChunk | RobotState | PoseReading)
        if isinstance(out, MessageError):
            assert len(str(out)) <= MAX_ERROR_TEXT
    assert worst < DECODE_BOUND_S, f"{kind}: worst decode {worst * 1e3:.1f} ms"
