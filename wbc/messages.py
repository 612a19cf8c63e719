"""Policy side <-> controller interface: ``EEChunk`` goes down, ``RobotState`` comes up.

A third, small message, :class:`Control`, carries link requests down (``hello``, ``estop``),
and a fourth, :class:`PoseReading`, brings the controller a pose sensor's (VIO's) reading of
the trunk when that sensor is not on the robot link.

Both messages are frozen dataclasses that validate themselves on construction, so an
instance that exists is well formed. Their arrays are float64 copies marked read-only.

On the wire (:func:`encode` / :func:`decode`) a message is one msgpack map::

    {"v": SCHEMA_VERSION, "type": "EEChunk" | "RobotState" | "Control" | "PoseReading",
     <fields>}

with every array written as ``{"shape": [d0, d1, ...], "data": <raw little-endian float64>}``
and scalars as msgpack ints / floats (float64, so the round trip is bit-exact). Decoding
checks the size limit, the version, the type tag, the exact key set, every type, shape and
byte length, and then the message's own validation; anything wrong raises
:class:`MessageError`. Nothing is ever pickled, and no msgpack extension type is accepted.

Timing diagram of a chunk (robot clock, seconds)::

    timestamps:  t_0 < t_1 < ... < t_{N-1}       (N <= MAX_CHUNK_LEN)
    T_odom_tcp:  T_0,  T_1, ...,  T_{N-1}         (N, 4, 4), tcp pose in odom
    gripper:     g_0,  g_1, ...,  g_{N-1}         (N,) [m], >= 0
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import msgpack
import numpy as np

from wbc.se3 import quat_to_mat

SCHEMA_VERSION = 1
"""Version of the wire schema; bumped on any incompatible change."""

MAX_CHUNK_LEN = 256
"""Most points an :class:`EEChunk` may hold."""

MAX_MESSAGE_BYTES = 1 << 20
"""Largest encoded message accepted by :func:`decode` (and produced by :func:`encode`) [B]."""

MAX_JOINTS = 128
"""Most joints a :class:`RobotState` may name."""

MAX_NAME_LEN = 128
"""Longest joint name [characters]."""

ROTATION_TOL = 1e-6
"""Tolerance on ``max|RᵀR - I|`` and ``|det R - 1|`` for a rotation block [-]."""

_QUAT_NORM_TOL = 1e-3  # how far from 1 the norm of an input quaternion may be [-]
_SEQ_MAX = (1 << 63) - 1


class ChunkError(ValueError):
    """An end-effector chunk that is malformed or that the trajectory buffer refuses."""


class RobotStateError(ValueError):
    """A RobotState that is malformed."""


class MessageError(ValueError):
    """Bytes that are not a valid encoded message (size, version, type, layout or content)."""


def _frozen_f64(x: Any, name: str, err: type[ValueError]) -> np.ndarray:
    """Copy ``x`` to a read-only float64 array, raising ``err`` if that is not possible."""
    try:
        a = np.array(x, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as e:
        raise err(f"{name} is not a numeric array: {e}") from None
    a.flags.writeable = False
    return a


def _check_finite(a: np.ndarray, name: str, err: type[ValueError]) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise err(f"{name} has a non-finite value at index {tuple(int(i) for i in bad)}")


def _check_transforms(t: np.ndarray, name: str, err: type[ValueError]) -> None:
    """``t`` (..., 4, 4): rigid transforms (orthonormal rotation, det +1, bottom row 0 0 0 1)."""
    bottom = t[..., 3, :]
    bad_bottom = np.any(bottom != np.array([0.0, 0.0, 0.0, 1.0]), axis=-1)
    if np.any(bad_bottom):
        i = np.argwhere(np.atleast_1d(bad_bottom))[0]
        raise err(f"{name}: bottom row is not [0, 0, 0, 1] at index {tuple(int(k) for k in i)}")
    r = t[..., :3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge finite entries: inf, refused
        ortho = np.max(np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)), axis=(-2, -1))
        det = np.linalg.det(r)
    ortho = np.where(np.isfinite(ortho), ortho, np.inf)
    det = np.where(np.isfinite(det), det, np.inf)
    bad = (ortho > ROTATION_TOL) | (np.abs(det - 1.0) > ROTATION_TOL)
    if np.any(bad):
        i = int(np.argmax(np.atleast_1d(bad)))
        o, d = np.atleast_1d(ortho)[i], np.atleast_1d(det)[i]
        where = f" at index {i}" if t.ndim == 3 else ""
        raise err(
            f"{name}: rotation is not a proper rotation{where} "
            f"(max|RᵀR - I| = {o:.3g}, det = {d:.9g}, tolerance {ROTATION_TOL:g})"
        )


def _check_seq(seq: Any) -> None:
    if isinstance(seq, bool) or not isinstance(seq, int | np.integer):
        raise ChunkError(f"seq must be an int, got {type(seq).__name__}")
    if not 0 <= int(seq) <= _SEQ_MAX:
        raise ChunkError(f"seq must be in [0, 2**63 - 1], got {seq}")


@dataclass(frozen=True, kw_only=True)
class EEChunk:
    """A timestamped chunk of end-effector targets from the policy.

    Attributes:
        seq: sequence number of the chunk, >= 0; the trajectory buffer refuses a chunk whose
            seq is older than the last one it accepted.
        timestamps: (N,) robot clock [s], strictly increasing, 1 <= N <= MAX_CHUNK_LEN.
        T_odom_tcp: (N, 4, 4) target tcp poses in odom (rigid transforms).
        gripper_width: (N,) target gripper opening [m], >= 0.

    Raises:
        ChunkError: on construction, naming the first problem found.
    """

    seq: int
    timestamps: np.ndarray
    T_odom_tcp: np.ndarray
    gripper_width: np.ndarray

    def __post_init__(self) -> None:
        _check_seq(self.seq)
        object.__setattr__(self, "seq", int(self.seq))
        for name in ("timestamps", "T_odom_tcp", "gripper_width"):
            object.__setattr__(self, name, _frozen_f64(getattr(self, name), name, ChunkError))
        ts, tf, gw = self.timestamps, self.T_odom_tcp, self.gripper_width
        if ts.ndim != 1:
            raise ChunkError(f"timestamps must have shape (N,), got {ts.shape}")
        n = ts.shape[0]
        if n == 0:
            raise ChunkError("chunk is empty (N = 0)")
        if n > MAX_CHUNK_LEN:
            raise ChunkError(f"chunk has {n} points, more than MAX_CHUNK_LEN = {MAX_CHUNK_LEN}")
        if tf.shape != (n, 4, 4):
            raise ChunkError(f"T_odom_tcp must have shape ({n}, 4, 4), got {tf.shape}")
        if gw.shape != (n,):
            raise ChunkError(f"gripper_width must have shape ({n},), got {gw.shape}")
        for name in ("timestamps", "T_odom_tcp", "gripper_width"):
            _check_finite(getattr(self, name), name, ChunkError)
        dt = np.diff(ts)
        if np.any(dt <= 0.0):
            i = int(np.argmax(dt <= 0.0))
            raise ChunkError(
                f"timestamps must be strictly increasing: t[{i + 1}] = {ts[i + 1]!r} "
                f"<= t[{i}] = {ts[i]!r}"
            )
        _check_transforms(tf, "T_odom_tcp", ChunkError)
        if np.any(gw < 0.0):
            i = int(np.argmax(gw < 0.0))
            raise ChunkError(f"gripper_width[{i}] = {gw[i]!r} is negative")

    @classmethod
    def from_pos_quat(
        cls,
        seq: int,
        timestamps: np.ndarray,
        pos: np.ndarray,
        quat_wxyz: np.ndarray,
        gripper_width: np.ndarray,
    ) -> EEChunk:
        """Build a chunk from positions and quaternions.

        Args:
            seq: sequence number, >= 0.
            timestamps: (N,) robot clock [s].
            pos: (N, 3) tcp positions in odom [m].
            quat_wxyz: (N, 4) tcp orientations in odom, wxyz; each is normalised, and one whose
                norm is more than 1e-3 away from 1 is refused.
            gripper_width: (N,) [m].

        Raises:
            ChunkError: if the inputs do not make a valid chunk.
        """
        p = _frozen_f64(pos, "pos", ChunkError)
        q = _frozen_f64(quat_wxyz, "quat_wxyz", ChunkError)
        ts = np.asarray(timestamps)
        n = ts.shape[0] if ts.ndim == 1 else -1
        if p.shape != (n, 3):
            raise ChunkError(f"pos must have shape (N, 3) with N = len(timestamps), got {p.shape}")
        if q.shape != (n, 4):
            raise ChunkError(
                f"quat_wxyz must have shape (N, 4) with N = len(timestamps), got {q.shape}"
            )
        _check_finite(p, "pos", ChunkError)
        _check_finite(q, "quat_wxyz", ChunkError)
        norm = np.linalg.norm(q, axis=-1)
        if np.any(np.abs(norm - 1.0) > _QUAT_NORM_TOL):
            i = int(np.argmax(np.abs(norm - 1.0)))
            raise ChunkError(f"quat_wxyz[{i}] has norm {norm[i]:.6g}, expected 1")
        t = np.zeros((n, 4, 4))
        if n > 0:
            t[:, :3, :3] = quat_to_mat(q)
        t[:, :3, 3] = p
        t[:, 3, 3] = 1.0
        return cls(seq=seq, timestamps=timestamps, T_odom_tcp=t, gripper_width=gripper_width)

    def __len__(self) -> int:
        """Number of points N."""
        return int(self.timestamps.shape[0])

    @property
    def pos(self) -> np.ndarray:
        """(N, 3) tcp positions in odom [m] (a view of ``T_odom_tcp``)."""
        return self.T_odom_tcp[:, :3, 3]

    @property
    def t_start(self) -> float:
        """First timestamp [s]."""
        return float(self.timestamps[0])

    @property
    def t_end(self) -> float:
        """Last timestamp [s]."""
        return float(self.timestamps[-1])


@dataclass(frozen=True, kw_only=True)
class RobotState:
    """What the controller reports up to the policy side (at >= 50 Hz).

    Attributes:
        t: robot clock [s].
        T_odom_tcp: (4, 4) estimated tcp pose in odom.
        gripper_width: measured gripper opening [m] (finite; may read slightly below 0).
        T_odom_base: (4, 4) estimated trunk pose in odom.
        joint_names: names of the joints in ``q``, unique, at most MAX_JOINTS.
        q: (nj,) joint positions [rad] or [m].

    Raises:
        RobotStateError: on construction, naming the first problem found.
    """

    t: float
    T_odom_tcp: np.ndarray
    gripper_width: float
    T_odom_base: np.ndarray
    joint_names: tuple[str, ...]
    q: np.ndarray

    def __post_init__(self) -> None:
        for name in ("t", "gripper_width"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
                raise RobotStateError(f"{name} must be a float, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                raise RobotStateError(f"{name} is not finite: {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("T_odom_tcp", "T_odom_base", "q"):
            object.__setattr__(self, name, _frozen_f64(getattr(self, name), name, RobotStateError))
        names = self.joint_names
        if isinstance(names, str) or not isinstance(names, tuple | list):
            raise RobotStateError("joint_names must be a tuple of str")
        names = tuple(names)
        object.__setattr__(self, "joint_names", names)
        if len(names) > MAX_JOINTS:
            raise RobotStateError(f"{len(names)} joints, more than MAX_JOINTS = {MAX_JOINTS}")
        for n in names:
            if not isinstance(n, str) or not 0 < len(n) <= MAX_NAME_LEN:
                raise RobotStateError(f"joint name {n!r} is not a str of 1..{MAX_NAME_LEN} chars")
        if len(set(names)) != len(names):
            raise RobotStateError("joint_names are not unique")
        for name in ("T_odom_tcp", "T_odom_base"):
            a = getattr(self, name)
            if a.shape != (4, 4):
                raise RobotStateError(f"{name} must have shape (4, 4), got {a.shape}")
            _check_finite(a, name, RobotStateError)
            _check_transforms(a, name, RobotStateError)
        if self.q.shape != (len(names),):
            raise RobotStateError(f"q must have shape ({len(names)},), got {self.q.shape}")
        _check_finite(self.q, "q", RobotStateError)


CONTROL_COMMANDS = ("hello", "estop", "sync", "reset")
"""What a :class:`Control` may ask: ``hello`` (register for RobotState, no effect on the
robot), ``estop`` (the controller goes to joint damping and stays there until restarted),
``sync`` (answered with the same Control once everything sent before it is handled) or
``reset`` (forget the trajectory, re-zero odom at the current base pose, hold)."""

MAX_REASON_LEN = 256
"""Longest :attr:`Control.reason` [characters]."""


class ControlError(ValueError):
    """A Control message that is malformed."""


@dataclass(frozen=True, kw_only=True)
class Control:
    """A link-level request from the policy side to the controller.

    Attributes:
        command: one of :data:`CONTROL_COMMANDS`.
        reason: free text for the log, at most MAX_REASON_LEN characters.

    Raises:
        ControlError: on construction, naming the problem.
    """

    command: str
    reason: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.command, str) or self.command not in CONTROL_COMMANDS:
            raise ControlError(
                f"command must be one of {CONTROL_COMMANDS}, got {_short(self.command)}"
            )
        if not isinstance(self.reason, str) or len(self.reason) > MAX_REASON_LEN:
            raise ControlError(f"reason must be a str of at most {MAX_REASON_LEN} characters")


class PoseReadingError(ValueError):
    """A PoseReading that is malformed."""


@dataclass(frozen=True, kw_only=True)
class PoseReading:
    """One pose-sensor (VIO) reading of the trunk, sent to the controller.

    The controller's odom becomes the sensor's frame: a reading that arrives before the
    first tick after a ``reset`` is where the estimator starts; later ones correct its drift
    (:class:`wbc.estimator.PoseMeasurement`, arriving at the tick they are handed over at).

    Attributes:
        t_capture: robot clock at which the pose was true [s].
        T_odom_base: (4, 4) the measured trunk pose in the sensor's odom frame.

    Raises:
        PoseReadingError: on construction, naming the problem.
    """

    t_capture: float
    T_odom_base: np.ndarray

    def __post_init__(self) -> None:
        v = self.t_capture
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise PoseReadingError(f"t_capture must be a float, got {type(v).__name__}")
        if not math.isfinite(float(v)):
            raise PoseReadingError(f"t_capture is not finite: {v!r}")
        object.__setattr__(self, "t_capture", float(v))
        a = _frozen_f64(self.T_odom_base, "T_odom_base", PoseReadingError)
        if a.shape != (4, 4):
            raise PoseReadingError(f"T_odom_base must have shape (4, 4), got {a.shape}")
        _check_finite(a, "T_odom_base", PoseReadingError)
        _check_transforms(a, "T_odom_base", PoseReadingError)
        object.__setattr__(self, "T_odom_base", a)


# --------------------------------------------------------------------------------------------
# Wire codec
# --------------------------------------------------------------------------------------------

_ARRAY_FIELDS = {
    "EEChunk": ("timestamps", "T_odom_tcp", "gripper_width"),
    "RobotState": ("T_odom_tcp", "T_odom_base", "q"),
    "Control": (),
    "PoseReading": ("T_odom_base",),
}
_TYPES: dict[str, type] = {
    "EEChunk": EEChunk,
    "RobotState": RobotState,
    "Control": Control,
    "PoseReading": PoseReading,
}
_STR_FIELDS = frozenset(("command", "reason"))
_MAX_NDIM = 3


def _pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"shape": list(a.shape), "data": a.tobytes()}


Message = EEChunk | RobotState | Control | PoseReading


def encode(msg: Message) -> bytes:
    """Encode a message as msgpack bytes (see the module docstring for the layout).

    Args:
        msg: an :class:`EEChunk`, a :class:`RobotState`, a :class:`Control` or a
            :class:`PoseReading` (already validated by construction).

    Returns:
        The encoded bytes, at most MAX_MESSAGE_BYTES long.

    Raises:
        MessageError: if ``msg`` is of another type or too large to send.
    """
    tag = type(msg).__name__
    if type(msg) not in _TYPES.values():
        raise MessageError(f"cannot encode a {tag}; expected one of {sorted(_TYPES)}")
    body: dict[str, Any] = {"v": SCHEMA_VERSION, "type": tag}
    for f in fields(msg):
        v = getattr(msg, f.name)
        if f.name in _ARRAY_FIELDS[tag]:
            body[f.name] = _pack_array(v)
        elif f.name == "joint_names":
            body[f.name] = list(v)
        else:
            body[f.name] = v
    out = msgpack.packb(body, use_bin_type=True)
    if len(out) > MAX_MESSAGE_BYTES:
        raise MessageError(f"encoded {tag} is {len(out)} B, more than {MAX_MESSAGE_BYTES} B")
    return out


def _unpack_array(x: Any, name: str) -> np.ndarray:
    if not isinstance(x, dict) or set(x) != {"shape", "data"}:
        raise MessageError(f"field {name!r} must be a map with keys 'shape' and 'data'")
    shape, data = x["shape"], x["data"]
    if not isinstance(shape, list) or len(shape) > _MAX_NDIM:
        raise MessageError(f"field {name!r}: shape must be a list of at most {_MAX_NDIM} ints")
    for d in shape:
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= _MAX_ARRAY_ITEMS:
            raise MessageError(f"field {name!r}: bad shape {shape!r}")
    if not isinstance(data, bytes):
        raise MessageError(f"field {name!r}: data must be bytes, got {type(data).__name__}")
    n = math.prod(shape)
    if n > _MAX_ARRAY_ITEMS:
        raise MessageError(
            f"field {name!r}: shape {shape} holds {n} values, more than {_MAX_ARRAY_ITEMS}"
        )
    if len(data) != 8 * n:
        raise MessageError(
            f"field {name!r}: shape {shape} needs {8 * n} B of float64, got {len(data)} B"
        )
    return np.frombuffer(data, dtype="<f8").astype(np.float64).reshape(shape)


# The reader below parses only the subset of msgpack the schema uses, looking at each
# item's first byte before unpacking it, so a hostile message can never make msgpack build
# a large structure (1 MiB of nested empty arrays is a million Python lists): the work is
# bounded by the schema (<= _MAX_FIELDS fields, lists of <= MAX_JOINTS scalars), not by the
# input. msgpack's own max_*_len bounds stay on as a second line.
_K_INT, _K_FLOAT, _K_STR, _K_BIN, _K_ARRAY, _K_MAP, _K_NIL, _K_BOOL, _K_EXT, _K_BAD = range(10)
_KIND_NAMES = ("int", "float", "str", "bin", "array", "map", "nil", "bool", "ext", "reserved")


def _kind_table() -> bytes:
    k = bytearray([_K_INT]) * 256  # 0x00-0x7f positive fixint, 0xe0-0xff negative fixint
    k[0x80:0x90] = bytes([_K_MAP]) * 16
    k[0x90:0xA0] = bytes([_K_ARRAY]) * 16
    k[0xA0:0xC0] = bytes([_K_STR]) * 32
    k[0xC0] = _K_NIL
    k[0xC1] = _K_BAD
    k[0xC2] = k[0xC3] = _K_BOOL
    k[0xC4:0xC7] = bytes([_K_BIN]) * 3
    k[0xC7:0xCA] = bytes([_K_EXT]) * 3
    k[0xCA] = k[0xCB] = _K_FLOAT
    k[0xD4:0xD9] = bytes([_K_EXT]) * 5
    k[0xD9:0xDC] = bytes([_K_STR]) * 3
    k[0xDC] = k[0xDD] = _K_ARRAY
    k[0xDE] = k[0xDF] = _K_MAP
    return bytes(k)


_KIND = _kind_table()
_SCALARS = frozenset((_K_INT, _K_FLOAT, _K_STR, _K_BIN, _K_NIL, _K_BOOL))
_MAX_FIELDS = 2 + max(len(fields(c)) for c in _TYPES.values())  # + "v" and "type"
_MAX_ARRAY_ITEMS = 16 * MAX_CHUNK_LEN  # most float64 values any array field holds
_MAX_STR_BYTES = 4 * MAX_NAME_LEN  # a joint name of MAX_NAME_LEN 4-byte UTF-8 characters
_MAX_KEY_REPR = 40  # characters of an unknown key shown in an error


class _Reader:
    """Schema-bounded msgpack reader over one message's bytes."""

    def __init__(self, raw: bytes) -> None:
        self.raw = raw
        self.up = msgpack.Unpacker(
            None,
            raw=False,
            use_list=True,
            strict_map_key=True,
            ext_hook=_refuse_ext,
            timestamp=0,
            max_buffer_size=MAX_MESSAGE_BYTES,
            max_str_len=_MAX_STR_BYTES,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_array_len=MAX_JOINTS,
            max_map_len=_MAX_FIELDS,
            max_ext_len=0,
        )
        self.up.feed(raw)

    def kind(self) -> int:
        pos = self.up.tell()
        if pos >= len(self.raw):
            raise MessageError("not a valid msgpack message: truncated")
        k = _KIND[self.raw[pos]]
        if k == _K_EXT:
            raise MessageError("msgpack extension type is not allowed")
        if k == _K_BAD:
            raise MessageError(f"not a valid msgpack message: reserved byte at {pos}")
        return k

    def scalar(self, where: str) -> Any:
        k = self.kind()
        if k not in _SCALARS:
            raise MessageError(f"{where}: expected a scalar, got a msgpack {_KIND_NAMES[k]}")
        return self.up.unpack()

    def key(self) -> str:
        if self.kind() != _K_STR:
            raise MessageError("not a valid msgpack message: map keys must be str")
        return self.up.unpack()

    def value(self, where: str) -> Any:
        """A field: a scalar, a list of <= MAX_JOINTS scalars, or a map of <= 2 entries whose
        values are scalars or lists of <= _MAX_NDIM scalars (the array layout)."""
        k = self.kind()
        if k in _SCALARS:
            return self.up.unpack()
        if k == _K_ARRAY:
            n = self.up.read_array_header()
            if n > MAX_JOINTS:
                raise MessageError(f"{where}: list of {n} items, more than {MAX_JOINTS}")
            return [self.scalar(where) for _ in range(n)]
        n = self.up.read_map_header()
        if n > 2:
            raise MessageError(f"field {where!r} must be a map with keys 'shape' and 'data'")
        out: dict[str, Any] = {}
        for _ in range(n):
            key = self.key()
            if self.kind() == _K_ARRAY:
                m = self.up.read_array_header()
                if m > _MAX_NDIM:
                    raise MessageError(
                        f"field {where!r}: shape must be a list of at most {_MAX_NDIM} ints"
                    )
                out[key] = [self.scalar(where) for _ in range(m)]
            else:
                out[key] = self.scalar(where)
        return out

    def message(self) -> dict[str, Any]:
        k = self.kind()
        if k != _K_MAP:
            raise MessageError(
                f"not a valid msgpack message: it must be a msgpack map, got {_KIND_NAMES[k]}"
            )
        n = self.up.read_map_header()
        if n > _MAX_FIELDS:
            raise MessageError(
                f"not a valid msgpack message: a map of {n} fields, more than {_MAX_FIELDS}"
            )
        body: dict[str, Any] = {}
        for _ in range(n):
            key = self.key()
            if key in body:
                raise MessageError(f"field {_short(key)} appears twice")
            body[key] = self.value(key)
        if self.up.tell() != len(self.raw):
            raise MessageError(
                f"not a valid msgpack message: {len(self.raw) - self.up.tell()} B of trailing data"
            )
        return body


def _short(key: Any) -> str:
    r = repr(key)
    return r if len(r) <= _MAX_KEY_REPR else r[: _MAX_KEY_REPR - 3] + "..."


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Decode and validate bytes produced by :func:`encode`.

    Any input ends, within a few milliseconds, in the message or in :class:`MessageError`:
    the size cap counts bytes (``memoryview.nbytes``, whatever its item size), and the
    reader parses only the schema's subset of msgpack (see :class:`_Reader`), never building
    a structure from a hostile message.

    Args:
        data: the received bytes (bytes, bytearray or any memoryview).

    Returns:
        The message, exactly as it was encoded.

    Raises:
        MessageError: on anything wrong: size, garbage or truncated bytes, wrong schema
            version, unknown type tag, missing or unknown fields, wrong types, shapes or byte
            lengths, or content that fails the message's own validation (chained as cause).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(f"expected bytes, got {type(data).__name__}")
    view = memoryview(data)
    if view.nbytes > MAX_MESSAGE_BYTES:
        raise MessageError(f"message is {view.nbytes} B, more than {MAX_MESSAGE_BYTES} B")
    if view.nbytes == 0:
        raise MessageError("message is empty")
    raw = data if isinstance(data, bytes) else view.tobytes()
    try:
        body = _Reader(raw).message()
    except MessageError:
        raise
    except (msgpack.UnpackException, ValueError, TypeError, UnicodeDecodeError) as e:
        raise MessageError(f"not a valid msgpack message: {type(e).__name__}: {e}") from None
    version = body.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise MessageError("message has no integer schema version 'v'")
    if version != SCHEMA_VERSION:
        raise MessageError(f"schema version {version}, this side speaks {SCHEMA_VERSION}")
    tag = body.get("type")
    if not isinstance(tag, str) or tag not in _TYPES:
        raise MessageError(f"unknown message type {_short(tag)}; expected one of {sorted(_TYPES)}")
    cls = _TYPES[tag]
    expected = {f.name for f in fields(cls)} | {"v", "type"}
    if set(body) != expected:
        missing = sorted(expected - set(body))
        extra = sorted(k[:_MAX_KEY_REPR] for k in set(body) - expected)
        raise MessageError(f"{tag}: missing fields {missing}, unknown fields {extra}")
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        v = body[f.name]
        if f.name in _ARRAY_FIELDS[tag]:
            kwargs[f.name] = _unpack_array(v, f.name)
        elif f.name == "joint_names":
            if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
                raise MessageError(f"{tag}.joint_names must be a list of str")
            kwargs[f.name] = tuple(v)
        elif f.name in _STR_FIELDS:
            if not isinstance(v, str):
                raise MessageError(f"{tag}.{f.name} must be a str, got {type(v).__name__}")
            kwargs[f.name] = v
        elif f.name == "seq":
            if isinstance(v, bool) or not isinstance(v, int):
                raise MessageError(f"{tag}.seq must be an int, got {type(v).__name__}")
            kwargs[f.name] = v
        else:  # float scalars
            if not isinstance(v, float):
                raise MessageError(f"{tag}.{f.name} must be a float, got {type(v).__name__}")
            kwargs[f.name] = v
    try:
        return cls(**kwargs)
    except (ChunkError, RobotStateError, ControlError, PoseReadingError) as e:
        raise MessageError(f"invalid {tag}: {e}") from e


def _refuse_ext(code: int, data: bytes) -> Any:
    raise MessageError(f"msgpack extension type {code} is not allowed")
