"""The replay buffer round-trips, appends atomically, survives crashes and reads UMI's stores."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numcodecs
import numpy as np
import pytest
import zarr

from legs_f2f.data import ReplayBuffer, ReplayBufferError


def _episode(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "camera0_rgb": rng.integers(0, 256, (n, 8, 10, 3), dtype=np.uint8),
        "object_mask": rng.random((n, 8, 10)) > 0.5,
        "robot0_eef_pos": rng.normal(size=(n, 3)),
        "robot0_gripper_width": rng.random((n, 1)).astype(np.float32),
    }


def _assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("fmt", [2, 3])
def test_round_trip(tmp_path: Path, fmt: int) -> None:
    rng = np.random.default_rng(0)
    eps = [_episode(rng, n) for n in (5, 1, 7)]
    buf = ReplayBuffer.create(tmp_path / "d.zarr", zarr_format=fmt)
    assert [buf.add_episode(e, {"seed": i, "ok": i != 1}) for i, e in enumerate(eps)] == [0, 1, 2]
    buf.set_attrs(scene="unit")
    rd = ReplayBuffer.open(tmp_path / "d.zarr")
    assert rd.n_episodes == 3 and rd.n_steps == 13 and rd.episode_ends.tolist() == [5, 6, 13]
    assert rd.attrs["scene"] == "unit" and not rd.writable
    for i, e in enumerate(eps):
        _assert_same(rd.get_episode(i), e)
    _assert_same(rd.get_episode(-1), eps[-1])
    assert rd.get("robot0_eef_pos").shape == (13, 3)
    assert rd.get_meta("seed").tolist() == [0, 1, 2] and rd.get_meta("ok").tolist() == [1, 0, 1]
    with pytest.raises(IndexError, match="holds 3 episodes"):
        rd.episode_slice(3)
    with pytest.raises(KeyError, match="no data/nope"):
        rd.get("nope")
    with pytest.raises(ReplayBufferError, match="read-only"):
        rd.add_episode(eps[0])


def test_bad_episodes_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    buf = ReplayBuffer.create(tmp_path / "d.zarr")
    buf.add_episode(_episode(rng, 4))
    bad = _episode(rng, 3)
    bad["robot0_eef_pos"] = bad["robot0_eef_pos"].astype(np.float32)
    with pytest.raises(ReplayBufferError, match="robot0_eef_pos"):
        buf.add_episode(bad)
    extra = _episode(rng, 3) | {"new_key": np.zeros((3, 2))}
    with pytest.raises(ReplayBufferError, match="unknown \\['new_key'\\]"):
        buf.add_episode(extra)
    ragged = _episode(rng, 3)
    ragged["robot0_eef_pos"] = ragged["robot0_eef_pos"][:2]
    with pytest.raises(ReplayBufferError, match="common length"):
        buf.add_episode(ragged)
    with pytest.raises(ReplayBufferError, match="numeric scalar"):
        buf.add_episode(_episode(rng, 3), {"seed": "x"})
    rd = ReplayBuffer.open(tmp_path / "d.zarr")
    assert rd.n_steps == 4 and all(rd.get(k).shape[0] == 4 for k in rd.keys)


def test_bad_paths_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no replay buffer"):
        ReplayBuffer.open(tmp_path / "missing.zarr")
    ReplayBuffer.create(tmp_path / "d.zarr")
    with pytest.raises(FileExistsError, match="mode='a'"):
        ReplayBuffer.create(tmp_path / "d.zarr")
    zarr.open_group(tmp_path / "other.zarr", mode="w").create_group("x")
    with pytest.raises(ReplayBufferError, match="not a replay buffer"):
        ReplayBuffer.open(tmp_path / "other.zarr")
    with pytest.raises(ReplayBufferError, match="mode"):
        ReplayBuffer.open(tmp_path / "d.zarr", mode="w")  # type: ignore[arg-type]


class _Crash(RuntimeError):
    pass


def _crash_on(monkeypatch: pytest.MonkeyPatch, name_suffix: str) -> None:
    """Make the next write into an array whose name ends with ``name_suffix`` raise."""
    original = zarr.Array.__setitem__

    def setitem(self, key, value):  # noqa: ANN001
        if self.name.endswith(name_suffix):
            raise _Crash(f"simulated crash writing {self.name}")
        return original(self, key, value)

    monkeypatch.setattr(zarr.Array, "__setitem__", setitem)


@pytest.mark.parametrize(
    "where",
    ["object_mask", "robot0_gripper_width", "seed", "episode_ends"],
    ids=lambda w: f"in_{w}",
)
def test_crash_mid_append_loses_only_that_episode(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    rng = np.random.default_rng(2)
    eps = [_episode(rng, n) for n in (6, 4, 5)]
    buf = ReplayBuffer.create(tmp_path / "d.zarr")
    buf.add_episode(eps[0], {"seed": 10})
    buf.add_episode(eps[1], {"seed": 11})
    with monkeypatch.context() as m:
        _crash_on(m, where)
        with pytest.raises(_Crash):
            buf.add_episode(eps[2], {"seed": 12})
    # a reader sees the two committed episodes, never the half-written one
    rd = ReplayBuffer.open(tmp_path / "d.zarr")
    assert rd.n_episodes == 2 and rd.n_steps == 10
    assert all(rd.get(k).shape[0] == 10 for k in rd.keys)
    _assert_same(rd.get_episode(1), eps[1])
    # appending again repairs the leftovers first, then continues
    ap = ReplayBuffer.open(tmp_path / "d.zarr", mode="a")
    assert ap.repaired["steps"] == 5 and ap.repaired["episode_ends"] == (where == "episode_ends")
    ap.add_episode(eps[2], {"seed": 12})
    rd = ReplayBuffer.open(tmp_path / "d.zarr")
    assert rd.episode_ends.tolist() == [6, 10, 15] and rd.get_meta("seed").tolist() == [10, 11, 12]
    for i, e in enumerate(eps):
        _assert_same(rd.get_episode(i), e)


def test_killed_writer_process(tmp_path: Path) -> None:
    """A writer killed (os._exit, no cleanup) in the middle of an episode loses only it."""
    path = tmp_path / "d.zarr"
    script = textwrap.dedent(f"""
        import os, numpy as np, zarr
        from legs_f2f.data import ReplayBuffer
        rng = np.random.default_rng(0)
        ep = lambda n: {{"camera0_rgb": rng.integers(0, 256, (n, 8, 8, 3), dtype=np.uint8),
                         "robot0_eef_pos": rng.normal(size=(n, 3))}}
        buf = ReplayBuffer.create({str(path)!r})
        buf.add_episode(ep(3))
        buf.add_episode(ep(4))
        original = zarr.Array.__setitem__
        def die(self, key, value):
            original(self, key, value)
            os._exit(9)  # killed right after the first array of episode 2 is written
        zarr.Array.__setitem__ = die
        buf.add_episode(ep(6))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode == 9, proc.stderr.decode()
    raw = zarr.open_group(path, mode="r")
    assert raw["data/camera0_rgb"].shape[0] == 13  # the dead episode's frames are on disk
    rd = ReplayBuffer.open(path)
    assert rd.n_episodes == 2 and rd.get("camera0_rgb").shape[0] == 7
    ap = ReplayBuffer.open(path, mode="a")
    assert ap.repaired["steps"] == 6
    assert zarr.open_group(path, mode="r")["data/camera0_rgb"].shape[0] == 7


def test_corrupted_stores_are_reported(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    buf = ReplayBuffer.create(tmp_path / "d.zarr")
    buf.add_episode(_episode(rng, 3))
    buf.add_episode(_episode(rng, 3))
    ends = zarr.open_group(tmp_path / "d.zarr", mode="r+")["meta/episode_ends"]
    ends[:] = [4, 2]
    with pytest.raises(ReplayBufferError, match="not strictly increasing"):
        ReplayBuffer.open(tmp_path / "d.zarr")
    ends[:] = [3, 9]
    with pytest.raises(ReplayBufferError, match="has 6 steps but meta/episode_ends commits 9"):
        ReplayBuffer.open(tmp_path / "d.zarr")


def _write_umi(group: zarr.Group, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A small zarr-2 store in UMI's layout (as umi/common/replay_buffer.py writes it)."""
    n = 9
    data = {
        "camera0_rgb": rng.integers(0, 256, (n, 12, 16, 3), dtype=np.uint8),
        "robot0_eef_pos": rng.normal(size=(n, 3)).astype(np.float32),
        "robot0_eef_rot_axis_angle": rng.normal(size=(n, 3)).astype(np.float32),
        "robot0_gripper_width": rng.random((n, 1)).astype(np.float32),
        "robot0_demo_start_pose": rng.normal(size=(n, 6)),
        "robot0_demo_end_pose": rng.normal(size=(n, 6)),
    }
    d = group.create_group("data")
    for k, v in data.items():
        chunks = (1,) + v.shape[1:] if v.ndim == 4 else v.shape
        d.create_array(k, data=v, chunks=chunks, compressors=numcodecs.Blosc(cname="zstd"))
    group.create_group("meta").create_array("episode_ends", data=np.array([4, 9]), chunks=(2,))
    return data


@pytest.mark.parametrize("zip_store", [False, True], ids=["directory", "zip"])
def test_reads_umi_zarr2_stores(tmp_path: Path, zip_store: bool) -> None:
    rng = np.random.default_rng(4)
    if zip_store:
        path = tmp_path / "umi.zarr.zip"
        store = zarr.storage.ZipStore(path, mode="w")
        data = _write_umi(zarr.open_group(store, mode="w", zarr_format=2), rng)
        store.close()
    else:
        path = tmp_path / "umi.zarr"
        data = _write_umi(zarr.open_group(path, mode="w", zarr_format=2), rng)
        assert (path / "data" / "camera0_rgb" / ".zarray").exists()  # really the v2 layout
    rd = ReplayBuffer.open(path)
    assert rd.n_episodes == 2 and rd.n_steps == 9 and set(rd.keys) == set(data)
    ep = rd.get_episode(1)
    for k, v in data.items():
        np.testing.assert_array_equal(ep[k], v[4:9])
    if zip_store:
        with pytest.raises(ReplayBufferError, match="read-only"):
            ReplayBuffer.open(path, mode="a")
