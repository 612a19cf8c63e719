"""The replay buffer on the learning side: UMI's JPEG-XL stores open, a missing codec is a
clear error, and the legs_f2f path still re-exports the same buffer."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numcodecs
import numpy as np
import pytest
import zarr

from policy.data.replay_buffer import ReplayBuffer, ReplayBufferError

REPO = Path(__file__).resolve().parents[2]


def _write_umi_jpegxl(path: Path, zip_store: bool) -> dict[str, np.ndarray]:
    """A store written as UMI's pipeline writes one: zarr 2, camera0_rgb chunked per frame and
    compressed with imagecodecs' JPEG-XL (``JpegXl(level=..., numthreads=1)``), low-dim arrays
    with Blosc."""
    jpegxl = pytest.importorskip("imagecodecs.numcodecs")
    rng = np.random.default_rng(0)
    n = 6
    yy, xx = np.mgrid[0:24, 0:32]
    smooth = np.stack([(xx * 8 + t * 3) % 256 for t in range(n)]).astype(np.uint8)
    data = {
        "camera0_rgb": np.stack([smooth, smooth[:, ::-1], smooth // 2], axis=-1)[:, :24],
        "robot0_eef_pos": rng.normal(size=(n, 3)).astype(np.float32),
        "robot0_gripper_width": rng.random((n, 1)).astype(np.float32),
    }
    store = zarr.storage.ZipStore(path, mode="w") if zip_store else zarr.storage.LocalStore(path)
    root = zarr.open_group(store, mode="w", zarr_format=2)
    d = root.create_group("data")
    for k, v in data.items():
        if k == "camera0_rgb":
            comp, chunks = jpegxl.Jpegxl(level=99, numthreads=1), (1,) + v.shape[1:]
        else:
            comp, chunks = numcodecs.Blosc(cname="zstd", clevel=5), v.shape
        d.create_array(k, data=v, chunks=chunks, compressors=comp)
    root.create_group("meta").create_array("episode_ends", data=np.array([2, 6]), chunks=(2,))
    if zip_store:
        store.close()
    else:
        meta = (path / "data" / "camera0_rgb" / ".zarray").read_text()
        assert "imagecodecs_jpegxl" in meta  # really JPEG-XL, in the v2 layout
    return data


@pytest.mark.parametrize("zip_store", [False, True], ids=["directory", "zip"])
def test_umi_jpegxl_store_opens_and_reads(tmp_path: Path, zip_store: bool) -> None:
    path = tmp_path / ("umi.zarr.zip" if zip_store else "umi.zarr")
    data = _write_umi_jpegxl(path, zip_store)
    # A fresh process: nothing registered the codec before ReplayBuffer.open.
    code = textwrap.dedent(f"""
        import numpy as np
        from policy.data.replay_buffer import ReplayBuffer
        b = ReplayBuffer.open({str(path)!r})
        ep = b.get_episode(1)
        np.save({str(tmp_path / "rgb.npy")!r}, ep["camera0_rgb"])
        np.save({str(tmp_path / "pos.npy")!r}, ep["robot0_eef_pos"])
        print(b.n_episodes, b.n_steps)
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["2", "6"]
    rgb = np.load(tmp_path / "rgb.npy")
    assert rgb.shape == (4, 24, 32, 3) and rgb.dtype == np.uint8
    # JPEG-XL at level 99 is near lossless on this smooth image.
    err = np.abs(rgb.astype(int) - data["camera0_rgb"][2:].astype(int))
    assert err.mean() < 2.0
    np.testing.assert_array_equal(np.load(tmp_path / "pos.npy"), data["robot0_eef_pos"][2:])


def test_missing_codec_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "umi.zarr"
    _write_umi_jpegxl(path, zip_store=False)
    code = textwrap.dedent(f"""
        import sys
        sys.modules["imagecodecs"] = None  # as if imagecodecs were not installed
        sys.modules["imagecodecs.numcodecs"] = None
        from policy.data.replay_buffer import ReplayBuffer, ReplayBufferError
        try:
            ReplayBuffer.open({str(path)!r})
        except ReplayBufferError as e:
            print("ERR", e)
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ERR"), r.stdout
    assert "data/" in r.stdout and "imagecodecs_jpegxl" in r.stdout
    assert "pip install imagecodecs" in r.stdout


def test_legs_f2f_path_re_exports_the_same_buffer() -> None:
    import legs_f2f.data
    import legs_f2f.data.replay_buffer as old

    assert old.ReplayBuffer is ReplayBuffer and legs_f2f.data.ReplayBuffer is ReplayBuffer
    assert old.ReplayBufferError is ReplayBufferError


def test_policy_data_and_flow2future_need_no_mujoco_wbc_or_legs_f2f() -> None:
    mods = [
        "policy.data.replay_buffer",
        "policy.data.store_version",
        "policy.flow2future.config",
        "policy.flow2future.model",
        "policy.flow2future.paint",
        "policy.flow2future.checkpoint",
        "policy.flow2future.dataset",
        "policy.flow2future.train",
        "policy.flow2future.eval",
    ]
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "print(','.join(sorted(b for b in ('mujoco', 'wbc', 'legs_f2f') if b in sys.modules)))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_buffer_error_on_a_non_store(tmp_path: Path) -> None:
    (tmp_path / "x.zarr").mkdir()
    with pytest.raises(ReplayBufferError):
        ReplayBuffer.open(tmp_path / "x.zarr")
