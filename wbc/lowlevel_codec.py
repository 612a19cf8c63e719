"""Fixed-size codec of the Go2's ``unitree_go`` ``LowCmd_`` / ``LowState_`` (no DDS, no SDK).

Both messages are fixed-size IDL structs, so their serialised form (XCDR1, little endian,
behind the 4-byte encapsulation header ``00 01 00 00``) has every field at a fixed byte
offset. :class:`FixedCodec` lays out one preallocated buffer per message and hands out
numpy views of its fields (``codec["motor_cmd.q"]`` is a (20,) float32 view), so encoding is
writing into the views and copying the buffer, and decoding is copying the bytes in and
reading the views: a few microseconds instead of the ~150-250 µs of the Python IDL
serialiser. The bytes are the IDL serialiser's, byte for byte (tests/wbc/test_lowlevel_codec.py
checks this against ``unitree_sdk2py``'s types).

CRC as the firmware checks it: CRC-32 (polynomial 0x04C11DB7, initial value 0xFFFFFFFF, no
reflection, no final xor) over the message laid out as the C struct (natural alignment,
which differs from CDR: in CDR the first ``MotorCmd_`` starts at byte 22 of the payload,
in C at 24), taken as little-endian 32-bit words fed most significant bit first, all words
but the last (the ``crc`` field itself). :func:`crc32_words` computes it with ``zlib``
(bit-reversed input and output turn the reflected zlib CRC into this one).

Motor order on the Go2: slots 0-11 are FR, FL, RR, RL (hip, thigh, calf each); slots 12-19
are unused. See :mod:`wbc.robot_link_dds` for the joint map.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LOW_CMD",
    "LOW_STATE",
    "CodecError",
    "FixedCodec",
    "crc32_words",
    "low_cmd_codec",
    "low_state_codec",
]

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian (XCDR1), options 0
"""The 4-byte header of every serialised sample."""


class CodecError(ValueError):
    """Bytes that are not a sample of this message (size, header or CRC)."""


# A layout is a tuple of (name, type, count); type is a numpy scalar code or a nested layout.
MOTOR_CMD = (
    ("mode", "u1", 1),
    ("q", "f4", 1),
    ("dq", "f4", 1),
    ("tau", "f4", 1),
    ("kp", "f4", 1),
    ("kd", "f4", 1),
    ("reserve", "u4", 3),
)
BMS_CMD = (("off", "u1", 1), ("reserve", "u1", 3))
LOW_CMD = (
    ("head", "u1", 2),
    ("level_flag", "u1", 1),
    ("frame_reserve", "u1", 1),
    ("sn", "u4", 2),
    ("version", "u4", 2),
    ("bandwidth", "u2", 1),
    ("motor_cmd", MOTOR_CMD, 20),
    ("bms_cmd", BMS_CMD, 1),
    ("wireless_remote", "u1", 40),
    ("led", "u1", 12),
    ("fan", "u1", 2),
    ("gpio", "u1", 1),
    ("reserve", "u4", 1),
    ("crc", "u4", 1),
)
"""``unitree_go::msg::dds_::LowCmd_`` (812 B as a C struct)."""

IMU_STATE = (
    ("quaternion", "f4", 4),  # w, x, y, z
    ("gyroscope", "f4", 3),  # [rad/s]
    ("accelerometer", "f4", 3),  # [m/s²]
    ("rpy", "f4", 3),  # [rad]
    ("temperature", "u1", 1),
)
MOTOR_STATE = (
    ("mode", "u1", 1),
    ("q", "f4", 1),
    ("dq", "f4", 1),
    ("ddq", "f4", 1),
    ("tau_est", "f4", 1),
    ("q_raw", "f4", 1),
    ("dq_raw", "f4", 1),
    ("ddq_raw", "f4", 1),
    ("temperature", "u1", 1),
    ("lost", "u4", 1),
    ("reserve", "u4", 2),
)
BMS_STATE = (
    ("version_high", "u1", 1),
    ("version_low", "u1", 1),
    ("status", "u1", 1),
    ("soc", "u1", 1),
    ("current", "i4", 1),
    ("cycle", "u2", 1),
    ("bq_ntc", "u1", 2),
    ("mcu_ntc", "u1", 2),
    ("cell_vol", "u2", 15),
)
LOW_STATE = (
    ("head", "u1", 2),
    ("level_flag", "u1", 1),
    ("frame_reserve", "u1", 1),
    ("sn", "u4", 2),
    ("version", "u4", 2),
    ("bandwidth", "u2", 1),
    ("imu_state", IMU_STATE, 1),
    ("motor_state", MOTOR_STATE, 20),
    ("bms_state", BMS_STATE, 1),
    ("foot_force", "i2", 4),
    ("foot_force_est", "i2", 4),
    ("tick", "u4", 1),
    ("wireless_remote", "u1", 40),
    ("bit_flag", "u1", 1),
    ("adc_reel", "f4", 1),
    ("temperature_ntc1", "u1", 1),
    ("temperature_ntc2", "u1", 1),
    ("power_v", "f4", 1),
    ("power_a", "f4", 1),
    ("fan_frequency", "u2", 4),
    ("reserve", "u4", 1),
    ("crc", "u4", 1),
)
"""``unitree_go::msg::dds_::LowState_`` (1180 B as a C struct)."""


def _c_align(layout) -> int:
    return max(_c_align(t) if isinstance(t, tuple) else np.dtype(t).itemsize for _, t, _ in layout)


@dataclass(frozen=True)
class _Leaf:
    path: str  # "motor_cmd.q" (array-of-struct index dropped)
    dtype: str
    count: int
    cdr: int  # byte offset in the CDR payload
    c: int  # byte offset in the C struct


def _walk(layout, prefix: str, cdr: int, c: int, out: list[_Leaf]) -> tuple[int, int]:
    """Append the leaves of ``layout`` starting at (cdr, c); the offsets after it."""
    c_struct_start = c
    for name, t, n in layout:
        path = f"{prefix}{name}"
        if isinstance(t, tuple):
            al = _c_align(t)
            for _ in range(n):
                c = -(-c // al) * al
                cdr, c = _walk(t, path + ".", cdr, c, out)
        else:
            size = np.dtype(t).itemsize
            cdr = -(-cdr // size) * size  # CDR: each primitive aligned to its size
            c = -(-c // size) * size
            out.append(_Leaf(path, t, n, cdr, c))
            cdr += size * n
            c += size * n
    al = _c_align(layout)
    c = c_struct_start + -(-(c - c_struct_start) // al) * al  # C: trailing struct padding
    return cdr, c


_BITREV = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_BITREV_NP = np.frombuffer(_BITREV, dtype=np.uint8)


def crc32_words(words: bytes | np.ndarray) -> int:
    """The Unitree firmware's CRC-32 of little-endian 32-bit ``words`` (see module docstring).

    Args:
        words: a multiple of 4 bytes.

    Returns:
        The CRC as an unsigned 32-bit int.
    """
    w = np.frombuffer(words, dtype="<u4")
    msb_first = w.astype(">u4").tobytes().translate(_BITREV)
    r = zlib.crc32(msb_first) ^ 0xFFFFFFFF
    return int.from_bytes(r.to_bytes(4, "little").translate(_BITREV), "big")


class FixedCodec:
    """One fixed-size IDL message: a preallocated sample buffer and views of its fields.

    Args:
        layout: the message's layout (:data:`LOW_CMD`, :data:`LOW_STATE`).
        name: for error messages.

    Attributes:
        size: serialised size with the 4-byte header [B].
        c_size: size of the C struct [B] (what the CRC covers).
    """

    def __init__(self, layout, name: str) -> None:
        self.name = name
        leaves: list[_Leaf] = []
        cdr_end, c_end = _walk(layout, "", 0, 0, leaves)
        self.size = 4 + -(-cdr_end // 4) * 4  # cyclonedds pads a sample to 4 bytes
        self.c_size = c_end
        self._buf = np.zeros(self.size, dtype=np.uint8)
        self._buf[:4] = np.frombuffer(ENCAPSULATION, dtype=np.uint8)
        self._c = np.zeros(self.c_size, dtype=np.uint8)
        groups: dict[str, list[_Leaf]] = {}
        for lf in leaves:
            groups.setdefault(lf.path, []).append(lf)
        self._views: dict[str, np.ndarray] = {}
        src, dst = [], []
        for path, lfs in groups.items():
            dt = np.dtype(lfs[0].dtype).newbyteorder("<")
            n, size = lfs[0].count, dt.itemsize
            offs = [4 + lf.cdr for lf in lfs]
            steps = set(np.diff(offs)) if len(offs) > 1 else {n * size}
            if len(steps) == 1:
                shape = (len(lfs), n) if len(lfs) > 1 else (n,)
                strides = (next(iter(steps)), size) if len(lfs) > 1 else (size,)
                v = np.ndarray(shape, dt, buffer=self._buf, offset=offs[0], strides=strides)
                if n == 1:
                    v = v[..., 0]
                self._views[path] = v
            # else (only the first field of the first struct of an array is off-stride, a
            # u8 "mode"): reachable through set_bytes/scalars via the gather below only.
            for lf in lfs:
                for k in range(n * size):
                    src.append(4 + lf.cdr + k)
                    dst.append(lf.c + k)
        self._irregular = sorted(p for p in groups if p not in self._views)
        self._groups = groups
        self._src = np.array(src, dtype=np.intp)
        self._dst = np.array(dst, dtype=np.intp)
        # The CRC in one gather: each sample byte goes straight to its place in the C struct
        # with every 32-bit word's bytes reversed (most significant first) and each byte's
        # bits reversed, so zlib's reflected CRC-32 of that buffer is the firmware's CRC
        # reflected (see crc32_words); the crc word itself is left out.
        keep = self._dst < self.c_size - 4
        d = self._dst[keep]
        self._crc_src = self._src[keep]
        self._crc_dst = 4 * (d // 4) + 3 - d % 4
        self._crc_buf = np.zeros(self.c_size - 4, dtype=np.uint8)
        self._crc = self._views["crc"]
        self._f4 = self._buf.view("<f4")
        self._crc_off = 4 + groups["crc"][0].cdr

    def __getitem__(self, path: str) -> np.ndarray:
        """The live view of field ``path`` (``"motor_cmd.q"`` (20,), ``"tick"`` ())."""
        try:
            return self._views[path]
        except KeyError:
            raise KeyError(
                f"{self.name} has no strided field {path!r}; fields: {', '.join(self._views)}"
            ) from None

    @property
    def f4(self) -> np.ndarray:
        """The whole sample buffer as little-endian float32 words (for :meth:`float_index`)."""
        return self._f4

    def float_index(self, path: str) -> np.ndarray:
        """Indices into :attr:`f4` of the float32 field ``path``, one per element.

        Raises:
            CodecError: if the field is not float32 or not 4-byte aligned in the buffer.
        """
        lfs = self._groups[path]
        if lfs[0].dtype != "f4" or any((4 + lf.cdr) % 4 for lf in lfs):
            raise CodecError(f"{self.name}.{path} is not an aligned float32 field")
        return np.array([(4 + lf.cdr) // 4 + i for lf in lfs for i in range(lf.count)], np.intp)

    def set_all(self, path: str, value) -> None:
        """Set every element of field ``path`` (works for the off-stride u8 ``mode`` too)."""
        lfs = self._groups[path]
        dt = np.dtype(lfs[0].dtype).newbyteorder("<")
        vals = np.broadcast_to(np.asarray(value, dtype=dt), (len(lfs), lfs[0].count))
        for lf, v in zip(lfs, vals, strict=True):
            raw = np.frombuffer(np.ascontiguousarray(v).tobytes(), dtype=np.uint8)
            self._buf[4 + lf.cdr : 4 + lf.cdr + raw.size] = raw

    def get_all(self, path: str) -> np.ndarray:
        """(n_elements, count) copy of field ``path``, any layout."""
        lfs = self._groups[path]
        dt = np.dtype(lfs[0].dtype).newbyteorder("<")
        size = dt.itemsize * lfs[0].count
        return np.array(
            [np.frombuffer(self._buf[4 + lf.cdr : 4 + lf.cdr + size].tobytes(), dt) for lf in lfs]
        )

    def _crc_of(self, raw: np.ndarray) -> int:
        self._crc_buf[self._crc_dst] = _BITREV_NP[raw[self._crc_src]]
        r = zlib.crc32(self._crc_buf) ^ 0xFFFFFFFF
        return int.from_bytes(r.to_bytes(4, "little").translate(_BITREV), "big")

    def crc(self) -> int:
        """The firmware CRC of the sample now in the buffer."""
        return self._crc_of(self._buf)

    def c_struct(self) -> bytes:
        """The sample laid out as the C struct (what the CRC covers)."""
        self._c[self._dst] = self._buf[self._src]
        return self._c.tobytes()

    def encode(self, fill_crc: bool = True) -> bytes:
        """The serialised sample (with its header), CRC filled in first unless told not to."""
        if fill_crc:
            self._crc[...] = self.crc()
        return self._buf.tobytes()

    def decode(self, data: bytes | memoryview, check_crc: bool = False) -> None:
        """Load a serialised sample into the buffer (then read the views).

        Raises:
            CodecError: on a wrong size or header, or (``check_crc``) a CRC mismatch; the
                buffer then holds the previous sample.
        """
        if len(data) != self.size:
            raise CodecError(f"{self.name} sample is {len(data)} B, expected {self.size} B")
        raw = np.frombuffer(data, dtype=np.uint8)
        if raw[1] != 0x01 or raw[0] != 0 or raw[2] != 0 or raw[3] != 0:
            raise CodecError(f"{self.name} sample is not little-endian CDR (header {raw[:4]})")
        if check_crc:
            want = self._crc_of(raw)
            got = int(raw[self._crc_off : self._crc_off + 4].view("<u4")[0])
            if got != want:
                raise CodecError(f"{self.name} CRC {got:#010x} != {want:#010x}")
        self._buf[:] = raw


def low_cmd_codec() -> FixedCodec:
    """A fresh codec (own buffer) for ``LowCmd_``, header bytes set as the Go2 expects."""
    c = FixedCodec(LOW_CMD, "LowCmd_")
    c["head"][:] = (0xFE, 0xEF)
    c["level_flag"][...] = 0xFF  # low-level control
    return c


def low_state_codec() -> FixedCodec:
    """A fresh codec (own buffer) for ``LowState_``."""
    c = FixedCodec(LOW_STATE, "LowState_")
    c["head"][:] = (0xFE, 0xEF)
    return c
