"""Checkpoints round-trip and refuse corrupt or mismatched files; the train command is
deterministic and resumable, checks store versions, and eval writes its JSON."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from policy.data.replay_buffer import ReplayBuffer
from policy.data.store_version import SCENE_VERSIONS, StoreVersionError
from policy.flow2future import eval as f2f_eval
from policy.flow2future import train as f2f_train
from policy.flow2future.checkpoint import CheckpointError, load_flow2future, save_flow2future
from policy.flow2future.config import CPU
from policy.flow2future.dataset import load_steps, split_episodes
from policy.flow2future.model import Flow2Future


def _frames(rng: np.random.Generator, n: int = 6, size: int = 96) -> np.ndarray:
    return rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def test_round_trip_gives_the_same_predictions(tmp_path: Path):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = Flow2Future(CPU, flow_scale=3.5)
    frames = _frames(np.random.default_rng(0))
    save_flow2future(tmp_path / "f32", model, record_size=(96, 96))
    save_flow2future(tmp_path / "f16", model, record_size=(96, 96), half=True)
    p32, p16 = load_flow2future(tmp_path / "f32"), load_flow2future(tmp_path / "f16")
    assert p32.config == CPU and p32.record_size == (96, 96) and p32.flow_scale == 3.5
    assert (p32.config.n_frames, p32.config.horizon, p32.config.num_keypoints) == (6, 4, 4)
    from policy.flow2future.predictor import Flow2FuturePredictor

    ref = Flow2FuturePredictor(model).predict(frames)
    a, b = p32.predict(frames), p16.predict(frames[None])
    np.testing.assert_array_equal(a.keypoints, ref.keypoints)
    np.testing.assert_array_equal(a.flow, ref.flow)
    assert a.keypoints.shape == (1, 4, 2) and a.valid.dtype == bool and a.heatmap.shape[0] == 1
    np.testing.assert_allclose(b.flow, a.flow, atol=0.05 * max(1.0, np.abs(a.flow).max()))
    assert (tmp_path / "f16" / "model.safetensors").stat().st_size < 0.6 * (
        tmp_path / "f32" / "model.safetensors"
    ).stat().st_size
    # flow in pixels of the input: a 192² input doubles keypoints and flow of the same scene
    big = np.repeat(np.repeat(frames, 2, axis=1), 2, axis=2)
    c = p32.predict(big)
    np.testing.assert_allclose(c.flow, 2 * a.flow, rtol=0.05, atol=0.1)


def test_corrupt_and_mismatched_checkpoints_are_refused(tmp_path: Path):
    torch.manual_seed(0)
    save_flow2future(tmp_path / "ok", Flow2Future(CPU), record_size=(96, 96))
    import shutil

    def copy(name: str) -> Path:
        shutil.copytree(tmp_path / "ok", tmp_path / name)
        return tmp_path / name

    bad = copy("flipped")
    raw = bytearray((bad / "model.safetensors").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (bad / "model.safetensors").write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_flow2future(bad)

    bad = copy("other_arch")  # config says D 128, weights are D 96
    cfg = json.loads((bad / "config.json").read_text())
    cfg["model"]["dim"] = 128
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not match the architecture"):
        load_flow2future(bad)

    bad = copy("truncated")
    (bad / "model.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}")
    cfg = json.loads((bad / "config.json").read_text())
    import hashlib

    cfg["weights"]["sha256"] = hashlib.sha256((bad / "model.safetensors").read_bytes()).hexdigest()
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError):
        load_flow2future(bad)

    bad = copy("json")
    (bad / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_flow2future(bad)

    bad = copy("version")
    cfg = json.loads((bad / "config.json").read_text())
    cfg["format_version"] = 99
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="format version"):
        load_flow2future(bad)

    bad = copy("no_weights")
    (bad / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="missing"):
        load_flow2future(bad)
    with pytest.raises(CheckpointError, match="no config.json"):
        load_flow2future(tmp_path / "nowhere")


def _store(path: Path, *, n_episodes: int = 10, steps: int = 12, version: int | None = None):
    """A small store of a square moving at constant velocity, labelled as the recorder does
    (K = 4 keypoints on the square's quadrants, flow to t + 4)."""
    rng = np.random.default_rng(1)
    buf = ReplayBuffer.create(path)
    yy, xx = np.mgrid[0:48, 0:48]
    for _ in range(n_episodes):
        v = rng.uniform(-1.5, 1.5, 2)
        p0 = rng.uniform(16, 32, 2) - v * steps / 2
        centres = p0[None] + v[None] * np.arange(steps)[:, None]  # (N, 2)
        quad = np.array([[-2.0, -2.0], [2.0, -2.0], [-2.0, 2.0], [2.0, 2.0]])
        kp = (centres[:, None] + quad[None]).astype(np.float32)
        rgb = rng.integers(0, 30, (steps, 48, 48, 3)).astype(np.uint8)
        mask = np.zeros((steps, 48, 48), bool)
        for t, c in enumerate(centres):
            mask[t] = (np.abs(xx - c[0]) <= 4) & (np.abs(yy - c[1]) <= 4)
        rgb[mask] = 200
        grip = np.zeros_like(mask)
        grip[:, 40:] = True
        nog = rgb.copy()
        rgb[grip] = 90
        flow = np.zeros_like(kp)
        flow[:-4] = kp[4:] - kp[:-4]
        valid = np.zeros((steps, 4), bool)
        valid[:-4] = True
        buf.add_episode(
            {
                "camera0_rgb": rgb,
                "camera0_rgb_nogripper": nog,
                "gripper_mask": grip,
                "flow_keypoints": kp,
                "flow": flow,
                "flow_valid": valid,
                "flow_tracked": np.ones((steps, 4), bool),
            }
        )
    scene = "moving_banana"
    buf.set_attrs(
        scene=scene,
        scene_version=SCENE_VERSIONS[scene] if version is None else version,
        collect={"scene": scene, "flow_horizon": 4, "size": 48},
    )
    return path


def test_split_holds_out_the_last_tenth():
    assert split_episodes(200) == (range(0, 180), range(180, 200))
    assert split_episodes(60) == (range(0, 54), range(54, 60))
    assert split_episodes(5) == (range(0, 4), range(4, 5))


def test_train_is_deterministic_resumable_and_eval_writes_its_json(tmp_path: Path, capsys):
    store = str(_store(tmp_path / "s.zarr"))
    steps, info = load_steps([store], split="val", image_size=64, horizon=4)
    assert info["stores"][0]["split_episodes"] == [9, 10] and len(steps) == 12
    common = ["--data", store, "--config", "cpu", "--seed", "3", "--val-every", "3"]
    common += ["--no-progress", "--ckpt-every", "10", "--batch-size", "4"]
    f2f_train.main([*common, "--out", str(tmp_path / "a"), "--steps", "4"])
    f2f_train.main([*common, "--out", str(tmp_path / "b"), "--steps", "4", "--stop-after", "2"])
    assert not (tmp_path / "b" / "model.safetensors").exists()
    f2f_train.main(["--out", str(tmp_path / "b"), "--export-state"])  # a stopped run's model
    cfg = json.loads((tmp_path / "b" / "config.json").read_text())
    assert cfg["training"]["steps_done"] == 2 and cfg["training"]["steps"] == 4
    f2f_train.main([*common, "--out", str(tmp_path / "b"), "--steps", "4", "--resume"])
    wa = load_file(str(tmp_path / "a" / "model.safetensors"))
    wb = load_file(str(tmp_path / "b" / "model.safetensors"))
    assert set(wa) == set(wb)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0, msg=k)
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())
    assert cfg["model"]["image_size"] == 64 and cfg["model"]["horizon"] == 4
    assert cfg["normaliser"]["flow_scale_px"] > 0 and cfg["record_size"] == [48, 48]
    assert cfg["data"]["train"]["stores"][0]["digest"]
    assert cfg["training"]["command"].startswith("python -m policy.flow2future.train --data")
    log = [json.loads(x) for x in (tmp_path / "b" / "train_log.jsonl").read_text().splitlines()]
    assert [x["step"] for x in log] == [3, 4] and "val" in log[0]
    assert set(log[-1]["train"]) >= {"heatmap", "flow", "offset", "valid", "recon", "loss"}
    out = tmp_path / "e.json"
    f2f_eval.main(["--checkpoint", str(tmp_path / "a"), "--data", store, "--json", str(out)])
    res = json.loads(out.read_text())
    assert res["episodes"] == 1 and res["samples"] == 8
    assert set(res["epe_px"]) == {"learned", "zero_flow", "constant_velocity"}
    # constant velocity is exact but at each episode's first step (no previous keypoint)
    assert res["epe_px"]["zero_flow"] > 0.5
    assert res["epe_px"]["constant_velocity"] < 0.2 * res["epe_px"]["zero_flow"]
    assert {"start_err_px", "valid_precision"} <= set(res)
    assert res["ms_per_prediction"]["p50"] > 0 and res["ms_per_prediction"]["p99"] > 0


def test_training_refuses_an_old_store(tmp_path: Path, capsys):
    store = str(_store(tmp_path / "old.zarr", n_episodes=2, version=0))
    with pytest.raises(StoreVersionError, match="recollect"):
        f2f_train.train(
            [store], tmp_path / "x", model_config=CPU, config=f2f_train.TrainConfig(steps=1)
        )
    # the command line says the same as an error line, exit 2, no traceback
    assert f2f_train.main(["--data", store, "--out", str(tmp_path / "x"), "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "recollect" in err
    assert not (tmp_path / "x" / "model.safetensors").exists()


def test_wo_heatmap_variant_trains_and_loads(tmp_path: Path):
    store = str(_store(tmp_path / "s.zarr", n_episodes=3))
    f2f_train.main(
        ["--data", store, "--out", str(tmp_path / "w"), "--steps", "2", "--no-heatmap"]
        + ["--no-progress"]
    )
    p = load_flow2future(tmp_path / "w")
    assert p.config == dataclasses.replace(CPU, use_heatmap=False)
    pred = p.predict(np.zeros((6, 48, 48, 3), np.uint8))
    assert pred.heatmap is None and pred.flow.shape == (1, 4, 2)


def test_shipped_checkpoint_loads_and_predicts():
    path = Path(__file__).resolve().parents[2] / "checkpoints" / "flow2future" / "cpu"
    assert (path / "model.safetensors").stat().st_size < 25e6
    p = load_flow2future(path)
    assert (p.config.n_frames, p.config.horizon, p.config.num_keypoints) == (6, 4, 4)
    assert p.record_size == (96, 96)
    cfg = json.loads((path / "config.json").read_text())
    assert {s["scene"] for s in cfg["data"]["train"]["stores"]} == {
        "carrot_handover",
        "moving_banana",
        "pullback_car",
    }
    pred = p.predict(np.zeros((6, 96, 96, 3), np.uint8))
    assert np.isfinite(pred.flow).all() and pred.keypoints.shape == (1, 4, 2)
