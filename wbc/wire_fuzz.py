"""Hostile wire messages, as a client on the network could send them to the codec or a socket.

:func:`hostile_messages` draws from explicit kinds of attack (every draw from the caller's
``numpy.random.Generator``, so a run is repeatable); the codec's fuzz test, the chunk link's
test and ``benchmarks/onboard_link.py`` use it. Each message is at most
``wbc.messages.MAX_MESSAGE_BYTES`` long unless its kind is ``oversize``.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator

import msgpack
import numpy as np

from wbc.messages import MAX_MESSAGE_BYTES, SCHEMA_VERSION

__all__ = ["KINDS", "flood", "hostile_messages"]

KINDS = (
    "random",  # random bytes of random length
    "truncated",  # a valid message cut short
    "flipped",  # a valid message with a few bytes changed
    "wrong_type",  # a field replaced by a value of another msgpack type
    "nan",  # a valid layout with NaN / inf in the arrays
    "huge_array",  # a shape or data far beyond any message
    "nested",  # deeply nested or very long msgpack containers
    "many_keys",  # a map with many unknown keys
    "bad_tag",  # type tag that is a list, a map, an int or unknown
    "oversize",  # more bytes than the size cap
)

_ODD_VALUES = (None, True, 1, -1, 2**64 - 1, 1.5, float("nan"), "x", b"x", [], {}, [[1]], {"a": 1})


_MANY_KEYS = (9, 64, 4096, 150_000)  # unknown keys in a many_keys message (150k: ~1 MiB)


@functools.cache
def _many_keys(n: int) -> bytes:
    body = {"v": SCHEMA_VERSION, "type": "EEChunk"}
    body.update({f"{i:x}": 0 for i in range(n)})
    return _pack(body)


def _body(good: bytes) -> dict:
    return msgpack.unpackb(good, raw=False)


def _pack(body) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def _one(kind: str, rng: np.random.Generator, good: bytes) -> bytes:
    if kind == "random":
        return rng.bytes(int(rng.integers(1, 2048)))
    if kind == "truncated":
        return good[: int(rng.integers(1, len(good)))]
    if kind == "flipped":
        b = bytearray(good)
        for i in rng.integers(0, len(b), size=int(rng.integers(1, 8))):
            b[i] = int(rng.integers(0, 256))
        return bytes(b)
    if kind == "wrong_type":
        body = _body(good)
        key = list(body)[int(rng.integers(0, len(body)))]
        body[key] = _ODD_VALUES[int(rng.integers(0, len(_ODD_VALUES)))]
        return _pack(body)
    if kind == "nan":
        body = _body(good)
        arrays = [k for k, v in body.items() if isinstance(v, dict)]
        if not arrays:  # a message without arrays (Control): change a field's type instead
            return _one("wrong_type", rng, good)
        key = arrays[int(rng.integers(0, len(arrays)))]
        a = np.frombuffer(body[key]["data"], dtype="<f8").copy()
        a[int(rng.integers(0, a.size))] = (np.nan, np.inf, -np.inf)[int(rng.integers(0, 3))]
        body[key]["data"] = a.tobytes()
        return _pack(body)
    if kind == "huge_array":
        body = _body(good)
        arrays = [k for k, v in body.items() if isinstance(v, dict)]
        if not arrays:  # a message without arrays (Control): change a field's type instead
            return _one("wrong_type", rng, good)
        key = arrays[int(rng.integers(0, len(arrays)))]
        n = int(rng.integers(1 << 14, MAX_MESSAGE_BYTES // 8 - 64))
        if rng.random() < 0.5:
            body[key] = {"shape": [n], "data": bytes(8 * n)}
        else:
            body[key] = {"shape": [1 << 40, 1 << 40], "data": b""}
        return _pack(body)
    if kind == "nested":
        n = int(rng.integers(1 << 10, MAX_MESSAGE_BYTES - 8))
        if rng.random() < 0.5:  # one array of n empty arrays
            return b"\xdd" + n.to_bytes(4, "big") + b"\x90" * n
        return b"\x91" * n + b"\x90"  # n levels deep
    if kind == "many_keys":
        return _many_keys(_MANY_KEYS[int(rng.integers(0, len(_MANY_KEYS)))])
    if kind == "bad_tag":
        body = _body(good)
        body["type"] = ([1, 2], {"EEChunk": 1}, 7, "LowCmd", "EEChunk" * 50)[
            int(rng.integers(0, 5))
        ]
        return _pack(body)
    if kind == "oversize":
        return rng.bytes(MAX_MESSAGE_BYTES + int(rng.integers(1, 1024)))
    raise ValueError(f"unknown kind {kind!r}; kinds are {', '.join(KINDS)}")


def hostile_messages(
    rng: np.random.Generator,
    n: int,
    good: list[bytes],
    kinds: tuple[str, ...] = KINDS,
) -> Iterator[tuple[str, bytes]]:
    """Yield ``n`` hostile messages, cycling through ``kinds``.

    Args:
        rng: the only source of randomness.
        n: how many messages.
        good: valid encoded messages to derive the structured attacks from (non-empty).
        kinds: which attacks (a subset of :data:`KINDS`).

    Yields:
        ``(kind, bytes)`` pairs.

    Raises:
        ValueError: on an empty ``good`` or an unknown kind.
    """
    if not good:
        raise ValueError("hostile_messages needs at least one valid encoded message")
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise ValueError(f"unknown kinds {bad}; kinds are {', '.join(KINDS)}")
    for i in range(n):
        kind = kinds[i % len(kinds)]
        yield kind, _one(kind, rng, good[int(rng.integers(0, len(good)))])


def flood(endpoint: str, n: int, seed: int, duration_s: float) -> int:
    """Send ``n`` hostile messages to ``endpoint`` from a DEALER, as fast as it takes them,
    for at most ``duration_s`` [s]; the number handed to the socket."""
    import time

    import zmq

    from wbc.messages import Control, EEChunk, PoseReading, RobotState, encode

    c = EEChunk.from_pos_quat(
        1, np.array([0.0, 0.1]), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros(2)
    )
    s = RobotState(
        t=0.0,
        T_odom_tcp=np.eye(4),
        gripper_width=0.0,
        T_odom_base=np.eye(4),
        joint_names=("a",),
        q=np.zeros(1),
    )
    p = PoseReading(t_capture=0.0, T_odom_base=np.eye(4))
    good = [encode(c), encode(s), encode(Control(command="hello")), encode(p)]
    msgs = [m for _, m in hostile_messages(np.random.default_rng(seed), n, good)]
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RECONNECT_IVL, 5)  # [ms] back at once after an oversize drop
    sock.connect(endpoint)
    sent, t_stop = 0, time.monotonic() + duration_s
    for m in msgs:
        while time.monotonic() < t_stop:
            try:
                sock.send(m, zmq.NOBLOCK)
                sent += 1
                break
            except zmq.Again:
                time.sleep(0.0005)
    sock.close(0)
    ctx.term()
    return sent


def main(argv: list[str] | None = None) -> int:
    """``python -m wbc.wire_fuzz ENDPOINT N [--seed S --duration D]``: flood a chunk link."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m wbc.wire_fuzz", description=main.__doc__)
    ap.add_argument("endpoint")
    ap.add_argument("n", type=int)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=10.0, help="[s] give up after this long")
    a = ap.parse_args(argv)
    sent = flood(a.endpoint, a.n, a.seed, a.duration)
    print(f"sent {sent} of {a.n} hostile messages to {a.endpoint}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
