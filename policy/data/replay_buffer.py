"""A zarr replay buffer in UMI's layout, with atomic episode appends.

Layout (the same as UMI's ``ReplayBuffer``, so either side can read the other's data)::

    <store>/data/<key>        (N, ...) one array per key, N = total steps of all episodes
    <store>/meta/episode_ends (E,) int64, exclusive end index of each episode

UMI's keys are ``camera0_rgb`` (N, H, W, 3) uint8, ``robot0_eef_pos`` (N, 3) [m],
``robot0_eef_rot_axis_angle`` (N, 3) [rad], ``robot0_gripper_width`` (N, 1) [m],
``robot0_demo_start_pose`` / ``robot0_demo_end_pose`` (N, 6) [m, rad]; the recorder adds ours
(:mod:`legs_f2f.data.recorder`). The buffer itself is schema-free: the first episode fixes the
keys, dtypes and per-step shapes, and every later episode must match them.

Atomicity. Each file a zarr ``LocalStore`` writes is written to a temporary file and renamed,
so every single write is atomic; an append is ordered so that ``meta/episode_ends`` is the
commit point:

1. every ``data/<key>`` array is resized and the episode written into it;
2. ``meta/episode_ends`` is resized (its new last entry reads as the fill value 0), then
   the new end is written.

A reader trusts only ``meta/episode_ends``: steps past its last entry, and a trailing 0 left
by a crash between the two writes of step 2, are ignored. Opening with ``mode="a"`` truncates
those leftovers, so a crash loses at most the episode that was being written.

Stores written here are zarr format 2 by default (what UMI's zarr-2 code reads); format 3
is available. ``*.zip`` stores (UMI's ``.zarr.zip``) open read-only.

Codecs. UMI's pipeline compresses ``camera0_rgb`` with JPEG-XL, a codec of ``imagecodecs``
(id ``imagecodecs_jpegxl``) that numcodecs does not know by itself. :meth:`ReplayBuffer.open`
registers imagecodecs' numcodecs codecs (once, when first needed) so such stores open and
read; without imagecodecs installed an array with such a codec raises
:class:`ReplayBufferError` naming the codec and the package to install.

This module lives on the learning side (zarr and numcodecs only) so that training reads
stores with ``policy`` installed alone; ``legs_f2f.data.replay_buffer`` re-exports it.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Literal

import numcodecs
import numcodecs.errors
import numpy as np
import zarr
from zarr.codecs import BloscCodec
from zarr.storage import LocalStore, ZipStore

EPISODE_ENDS = "episode_ends"
_LOWDIM_CHUNK = 1024  # [steps] chunk length of arrays that are not images


class ReplayBufferError(RuntimeError):
    """A store that is not a replay buffer, is corrupted, or an episode that does not fit it."""


_IMAGE_CODECS_REGISTERED = False


def register_image_codecs() -> bool:
    """Register imagecodecs' numcodecs codecs (JPEG-XL, ...) with numcodecs, once.

    Returns:
        Whether imagecodecs is installed (and so its codecs are now registered).
    """
    global _IMAGE_CODECS_REGISTERED
    if _IMAGE_CODECS_REGISTERED:
        return True
    try:
        from imagecodecs.numcodecs import register_codecs
    except ImportError:
        return False
    register_codecs(verbose=False)
    _IMAGE_CODECS_REGISTERED = True
    return True


def _codec_error(path: Path, key: str, e: Exception) -> ReplayBufferError:
    hint = ""
    if isinstance(e, numcodecs.errors.UnknownCodecError):
        hint = (
            " (UMI stores camera0_rgb with imagecodecs' JPEG-XL codec: `pip install imagecodecs`)"
            if not register_image_codecs()
            else ""
        )
    return ReplayBufferError(f"{path}: cannot open {key}: {e}{hint}")


def _compressor(ndim: int, zarr_format: int) -> object:
    """Blosc-zstd; byte shuffle only for multi-byte low-dim data (images are uint8)."""
    if zarr_format == 2:
        shuffle = numcodecs.Blosc.NOSHUFFLE if ndim >= 3 else numcodecs.Blosc.SHUFFLE
        return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=shuffle)
    return BloscCodec(cname="zstd", clevel=3, shuffle="noshuffle" if ndim >= 3 else "shuffle")


def _chunks(shape: tuple[int, ...]) -> tuple[int, ...]:
    """Per-frame chunks for images (ndim >= 3), 1024-step chunks for low-dim arrays."""
    if len(shape) >= 3:
        return (1,) + tuple(shape[1:])
    return (_LOWDIM_CHUNK,) + tuple(shape[1:])


class ReplayBuffer:
    """Episodes of per-step arrays in a zarr group (use :meth:`create` or :meth:`open`).

    Attributes:
        path: where the store lives.
        writable: whether :meth:`add_episode` is allowed.
        repaired: what :meth:`open` in append mode removed: ``{"steps": n, "episode_ends": m}``
            (leftovers of an interrupted append), all zero when the store was clean.
    """

    def __init__(self, root: zarr.Group, *, path: Path, writable: bool) -> None:
        self._root = root
        self.path = path
        self.writable = writable
        self.repaired = {"steps": 0, "episode_ends": 0}
        if "data" not in root or "meta" not in root or EPISODE_ENDS not in root["meta"]:
            raise ReplayBufferError(
                f"{path} is not a replay buffer: it needs groups 'data' and 'meta' and the "
                f"array 'meta/{EPISODE_ENDS}'"
            )
        self._data: zarr.Group = root["data"]
        try:  # every array's metadata, codecs included, loads here
            self._ends_arr: zarr.Array = root["meta"][EPISODE_ENDS]
            self._ends = self._committed_ends()
        except numcodecs.errors.UnknownCodecError as e:
            raise _codec_error(path, "the arrays of data/", e) from e

    # --- construction ----------------------------------------------------------------------

    @classmethod
    def create(
        cls, path: str | Path, *, overwrite: bool = False, zarr_format: Literal[2, 3] = 2
    ) -> ReplayBuffer:
        """Make an empty buffer in a new directory store.

        Args:
            path: directory to create (``*.zip`` is refused: zip stores cannot be appended to
                atomically).
            overwrite: replace an existing store at ``path`` (otherwise that is an error, so
                nothing already saved is lost by accident).
            zarr_format: 2 (UMI's format, the default) or 3.

        Returns:
            The empty, writable buffer.
        """
        path = Path(path)
        if path.suffix == ".zip":
            raise ReplayBufferError(f"{path}: zip stores are read-only here; write a directory")
        if zarr_format not in (2, 3):
            raise ReplayBufferError(f"zarr_format must be 2 or 3, got {zarr_format!r}")
        if path.exists():
            if not overwrite:
                raise FileExistsError(f"{path} exists; open it with mode='a' to append")
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        root = zarr.open_group(LocalStore(path), mode="w", zarr_format=zarr_format)
        root.create_group("data")
        meta = root.create_group("meta")
        meta.create_array(
            EPISODE_ENDS,
            shape=(0,),
            dtype=np.int64,
            chunks=(_LOWDIM_CHUNK,),
            fill_value=0,
            compressors=None,
        )
        return cls(root, path=path, writable=True)

    @classmethod
    def open(cls, path: str | Path, *, mode: Literal["r", "a"] = "r") -> ReplayBuffer:
        """Open an existing buffer (ours, or UMI's zarr-2 ``.zarr`` / ``.zarr.zip``).

        Args:
            path: the store: a directory, or a ``*.zip`` file (read-only).
            mode: ``r`` to read, ``a`` to append (first removing what an interrupted append
                left behind; see :attr:`repaired`).

        Returns:
            The buffer.
        """
        path = Path(path)
        register_image_codecs()
        if mode not in ("r", "a"):
            raise ReplayBufferError(f"mode must be 'r' or 'a', got {mode!r}")
        if not path.exists():
            raise FileNotFoundError(f"no replay buffer at {path}")
        if path.suffix == ".zip":
            if mode == "a":
                raise ReplayBufferError(f"{path}: zip stores open read-only; use mode='r'")
            store = ZipStore(path, mode="r")
        else:
            if not path.is_dir():
                raise ReplayBufferError(f"{path} is neither a directory store nor a .zip")
            store = LocalStore(path, read_only=mode == "r")
        try:
            root = zarr.open_group(store, mode="r" if mode == "r" else "r+")
        except numcodecs.errors.UnknownCodecError as e:
            raise _codec_error(path, "the store", e) from e
        except (FileNotFoundError, ValueError, KeyError) as e:
            raise ReplayBufferError(f"{path} is not a zarr group: {e}") from e
        buf = cls(root, path=path, writable=mode == "a")
        if mode == "a":
            buf._repair()
        return buf

    # --- reading ---------------------------------------------------------------------------

    @property
    def episode_ends(self) -> np.ndarray:
        """(E,) int64 exclusive end step of each committed episode."""
        return self._ends.copy()

    @property
    def n_episodes(self) -> int:
        return int(self._ends.size)

    @property
    def n_steps(self) -> int:
        return int(self._ends[-1]) if self._ends.size else 0

    @property
    def keys(self) -> tuple[str, ...]:
        """Names of the ``data/`` arrays, sorted."""
        return tuple(sorted(self._data.array_keys()))

    @property
    def attrs(self) -> dict:
        """The store's root attributes (JSON), e.g. how the data was collected."""
        return dict(self._root.attrs)

    def set_attrs(self, **attrs: object) -> None:
        """Update root attributes (JSON-serialisable values)."""
        self._check_writable()
        self._root.attrs.update(attrs)

    def episode_slice(self, i: int) -> slice:
        """Steps of episode ``i`` (negative counts from the end)."""
        n = self.n_episodes
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range; the buffer holds {n} episodes")
        i %= n
        start = int(self._ends[i - 1]) if i > 0 else 0
        return slice(start, int(self._ends[i]))

    def get(self, key: str, steps: slice | None = None) -> np.ndarray:
        """Read ``data/<key>`` over ``steps`` (default: every committed step).

        Returns:
            (n, ...) the array's values; never a step past the last committed episode.
        """
        arr = self._array(key)
        start, stop, _ = (steps or slice(None)).indices(self.n_steps)
        try:
            return arr[start : max(start, stop)]
        except Exception as e:  # a codec that is not installed, a truncated chunk
            raise ReplayBufferError(f"{self.path}: cannot read data/{key}: {e}") from e

    def get_episode(self, i: int, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Episode ``i`` as ``{key: (T, ...)}`` (all keys by default)."""
        sl = self.episode_slice(i)
        return {k: self.get(k, sl) for k in (keys or self.keys)}

    def _array(self, key: str) -> zarr.Array:
        if key not in self._data:
            raise KeyError(f"no data/{key} in {self.path}; keys: {', '.join(self.keys)}")
        return self._data[key]

    def _committed_ends(self) -> np.ndarray:
        try:
            ends = np.asarray(self._ends_arr[:], dtype=np.int64)
        except Exception as e:
            raise ReplayBufferError(f"{self.path}: meta/{EPISODE_ENDS} is unreadable: {e}") from e
        if ends.size and ends[-1] == 0:
            ends = ends[:-1]  # resized by an append that died before writing the end
        if ends.size and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
            raise ReplayBufferError(
                f"{self.path}: meta/{EPISODE_ENDS} is corrupted (not strictly increasing "
                f"positive step counts): {ends.tolist()[:20]}"
            )
        n = int(ends[-1]) if ends.size else 0
        for k in self._data.array_keys():
            length = self._data[k].shape[0]
            if length < n:
                raise ReplayBufferError(
                    f"{self.path}: data/{k} has {length} steps but meta/{EPISODE_ENDS} "
                    f"commits {n}; the store is corrupted"
                )
        for k in self._root["meta"].array_keys():
            if k != EPISODE_ENDS and self._root["meta"][k].shape[0] < ends.size:
                raise ReplayBufferError(
                    f"{self.path}: meta/{k} has {self._root['meta'][k].shape[0]} entries for "
                    f"{ends.size} episodes; the store is corrupted"
                )
        return ends

    # --- writing ---------------------------------------------------------------------------

    def _check_writable(self) -> None:
        if not self.writable:
            raise ReplayBufferError(f"{self.path} is open read-only; open it with mode='a'")

    def _repair(self) -> None:
        """Drop what an interrupted append left past the commit point."""
        n = self.n_steps
        for k in list(self._data.array_keys()):
            arr = self._data[k]
            if self.n_episodes == 0:
                self.repaired["steps"] = max(self.repaired["steps"], arr.shape[0])
                del self._data[k]  # no schema is committed yet
            elif arr.shape[0] > n:
                self.repaired["steps"] = max(self.repaired["steps"], arr.shape[0] - n)
                arr.resize((n,) + arr.shape[1:])
        for k in self._meta_keys():
            arr = self._root["meta"][k]
            if self.n_episodes == 0:
                del self._root["meta"][k]
            elif arr.shape[0] > self.n_episodes:
                arr.resize((self.n_episodes,))
        if self._ends_arr.shape[0] > self.n_episodes:
            self.repaired["episode_ends"] = self._ends_arr.shape[0] - self.n_episodes
            self._ends_arr.resize((self.n_episodes,))

    def _validate(self, episode: dict[str, np.ndarray]) -> int:
        if not episode:
            raise ReplayBufferError("an episode needs at least one array")
        lengths = {k: np.shape(v)[0] if np.ndim(v) else 0 for k, v in episode.items()}
        length = next(iter(lengths.values()))
        if length < 1 or any(n != length for n in lengths.values()):
            raise ReplayBufferError(f"episode arrays need one common length >= 1, got {lengths}")
        existing = set(self._data.array_keys())
        if existing:
            missing, extra = existing - set(episode), set(episode) - existing
            if missing or extra:
                raise ReplayBufferError(
                    f"episode keys do not match the buffer: missing {sorted(missing)}, "
                    f"unknown {sorted(extra)}"
                )
            for k, v in episode.items():
                arr = self._data[k]
                v = np.asarray(v)
                if v.shape[1:] != arr.shape[1:] or v.dtype != arr.dtype:
                    raise ReplayBufferError(
                        f"data/{k}: episode gives {v.dtype} {v.shape[1:]} per step, the buffer "
                        f"holds {arr.dtype} {arr.shape[1:]}"
                    )
        for k, v in episode.items():
            if np.asarray(v).dtype == object:
                raise ReplayBufferError(f"data/{k}: object arrays cannot be stored")
        return length

    def _validate_meta(self, meta: dict[str, object]) -> dict[str, np.ndarray]:
        out = {}
        for k, v in meta.items():
            v = np.asarray(v)
            if k == EPISODE_ENDS or v.ndim != 0 or v.dtype == object or v.dtype.kind in "US":
                raise ReplayBufferError(f"episode meta {k!r} must be a numeric scalar, got {v!r}")
            out[k] = v
        existing = set(self._meta_keys())
        if self.n_episodes and existing != set(out):
            raise ReplayBufferError(
                f"episode meta keys {sorted(out)} do not match the buffer's {sorted(existing)}"
            )
        for k, v in out.items():
            if k in existing and np.dtype(self._root["meta"][k].dtype).kind != v.dtype.kind:
                raise ReplayBufferError(f"meta/{k}: {v.dtype} does not match the buffer's")
        return out

    def _meta_keys(self) -> tuple[str, ...]:
        return tuple(sorted(k for k in self._root["meta"].array_keys() if k != EPISODE_ENDS))

    def get_meta(self, key: str) -> np.ndarray:
        """(E,) per-episode values ``meta/<key>`` of the committed episodes."""
        if key not in self._meta_keys():
            raise KeyError(f"no meta/{key} in {self.path}; meta: {', '.join(self._meta_keys())}")
        return np.asarray(self._root["meta"][key][: self.n_episodes])

    def add_episode(
        self, episode: dict[str, np.ndarray], meta: dict[str, object] | None = None
    ) -> int:
        """Append one episode atomically.

        Args:
            episode: ``{key: (T, ...)}`` with one common length T >= 1; the first episode fixes
                the keys, dtypes and per-step shapes.
            meta: per-episode numeric scalars stored as ``meta/<key>`` (E,) (e.g. the seed,
                success); the first episode fixes the keys.

        Returns:
            The new episode's index.
        """
        self._check_writable()
        length = self._validate(episode)
        meta = self._validate_meta(meta or {})
        n = self.n_steps
        for k, v in episode.items():
            v = np.asarray(v)
            if k not in self._data:
                arr = self._data.create_array(
                    k,
                    shape=(0,) + v.shape[1:],
                    dtype=v.dtype,
                    chunks=_chunks(v.shape),
                    compressors=_compressor(v.ndim, self._root.metadata.zarr_format),
                    fill_value=0,
                )
            else:
                arr = self._data[k]
            arr.resize((n + length,) + v.shape[1:])
            arr[n : n + length] = v
        e = self.n_episodes
        group = self._root["meta"]
        for k, v in meta.items():
            if k not in group:
                arr = group.create_array(
                    k,
                    shape=(0,),
                    dtype=v.dtype,
                    chunks=(_LOWDIM_CHUNK,),
                    fill_value=0,
                    compressors=None,
                )
            else:
                arr = group[k]
            arr.resize((e + 1,))
            arr[e] = v
        # Commit point: the episode exists once its end is written.
        self._ends_arr.resize((e + 1,))
        self._ends_arr[e] = n + length
        self._ends = np.append(self._ends, np.int64(n + length))
        return e


__all__ = ["EPISODE_ENDS", "ReplayBuffer", "ReplayBufferError", "register_image_codecs"]
