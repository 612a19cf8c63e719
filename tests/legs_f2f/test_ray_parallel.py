"""The Ray path of legs_f2f.eval and legs_f2f.collect gives the serial run's results."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from legs_f2f import ray_pool
from legs_f2f.eval import main as eval_main


def _eval(out: Path, *extra: str) -> int:
    return eval_main(
        [
            "--scene",
            "carrot_handover",
            "--robot",
            "gripper",
            "--modes",
            "naive_async,vlash",
            "--policy",
            "expert",
            "--episodes",
            "2",
            "--seed",
            "11",
            "--out",
            str(out),
            "--no-progress",
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module's tests (the commands join it)."""
    if not ray_pool.ray_available():
        pytest.skip("ray not installed (the ray extra)")
    import ray

    ray_pool.init_ray(2)
    yield
    ray.shutdown()


def _rows(out: Path) -> list[dict]:
    recs = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    return sorted(recs, key=lambda r: (r["mode"], r["seed"]))


def test_two_worker_eval_equals_serial_row_for_row(tmp_path: Path, capsys, ray_instance) -> None:
    assert _eval(tmp_path / "serial") == 0
    assert _eval(tmp_path / "ray", "--workers", "2") == 0
    assert "on 2 workers" in capsys.readouterr().out
    a, b = _rows(tmp_path / "serial"), _rows(tmp_path / "ray")
    assert len(a) == len(b) == 4
    assert a == b  # every field of every episode, runtime statistics included
    ra = json.loads((tmp_path / "serial" / "results.json").read_text())
    rb = json.loads((tmp_path / "ray" / "results.json").read_text())
    assert ra == rb  # the same tables, in the same order


def test_without_ray_the_run_is_serial_and_says_how(monkeypatch, capsys) -> None:
    monkeypatch.setattr(ray_pool, "ray_available", lambda: False)
    assert ray_pool.parallel_request(2, None) is False
    msg = capsys.readouterr().out
    assert "running serially" in msg and "pip install" in msg and "[ray]" in msg
    assert ray_pool.parallel_request(1, None) is False  # nothing asked: nothing said
    assert capsys.readouterr().out == ""
    with pytest.raises(ray_pool.RayPoolError, match="workers"):
        ray_pool.check_workers(0, None)


def test_two_worker_collection_writes_the_serial_buffer(tmp_path: Path, ray_instance) -> None:
    from legs_f2f.collect import main as collect_main
    from legs_f2f.data import ReplayBuffer

    args = ["carrot_handover", "--episodes", "2", "--size", "16", "--seed", "4"]
    assert collect_main([*args, "--out", str(tmp_path / "s.zarr")]) == 0
    assert collect_main([*args, "--out", str(tmp_path / "r.zarr"), "--workers", "2"]) == 0
    a = ReplayBuffer.open(tmp_path / "s.zarr")
    b = ReplayBuffer.open(tmp_path / "r.zarr")
    assert a.n_episodes == b.n_episodes == 2
    np.testing.assert_array_equal(a.episode_ends, b.episode_ends)
    np.testing.assert_array_equal(a.get_meta("episode_seed"), [4, 5])
    np.testing.assert_array_equal(b.get_meta("episode_seed"), [4, 5])
    for k in a.keys:  # every array, images included (the renderer keeps no state of its own)
        np.testing.assert_array_equal(a.get(k), b.get(k), err_msg=k)
