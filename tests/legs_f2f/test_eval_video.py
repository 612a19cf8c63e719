"""legs_f2f.eval --video DIR: one MP4 per episode (third person | wrist view), ô(t+H) painted
in f2f with a painted checkpoint, serially and on Ray workers, and no result changed."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from legs_f2f.eval import main
from policy.diffusion import flow_paint
from policy.diffusion.train import dir_digest
from policy.flow2future.checkpoint import save_flow2future
from policy.flow2future.config import CPU
from policy.flow2future.model import Flow2Future

sys.path.insert(0, str(Path(__file__).parents[1] / "policy"))
from test_learned_oracle import _tiny_checkpoint  # noqa: E402
from test_ray_parallel import ray_instance  # noqa: E402, F401 - the module's Ray instance

VIEW = (240, 320)  # the third-person view (EpisodeConfig's); the wrist view is square
FRAME = (VIEW[0], VIEW[1] + VIEW[0], 3)


def _eval(out: Path, *extra: str, policy: str = "expert", modes: str = "vlash,f2f") -> int:
    return main(
        [
            "--scene",
            "carrot_handover",
            "--robot",
            "gripper",
            "--modes",
            modes,
            "--policy",
            policy,
            "--seed",
            "5",
            "--timeout-s",
            "1.5",
            "--out",
            str(out),
            "--no-progress",
            *extra,
        ]
    )


def _rows(out: Path) -> list[dict]:
    recs = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    return sorted(recs, key=lambda r: (r["mode"], r["seed"]))


def _frames(path: Path) -> np.ndarray:
    return iio.imread(path)  # (n, h, w, 3) uint8


def test_video_writes_an_mp4_per_episode_and_changes_no_result(tmp_path: Path) -> None:
    assert _eval(tmp_path / "plain", "--episodes", "2") == 0
    vid = tmp_path / "vid"
    assert _eval(tmp_path / "video", "--episodes", "2", "--video", str(vid)) == 0
    a, b = _rows(tmp_path / "plain"), _rows(tmp_path / "video")
    assert len(a) == 4 and a == b  # every field, runtime statistics included
    names = sorted(p.name for p in vid.iterdir())
    assert names == [f"carrot_handover_{m}_seed{s}.mp4" for m in ("f2f", "vlash") for s in (5, 6)]
    for p in vid.iterdir():
        f = _frames(p)
        # a frame per camera period (10 Hz) up to the 1.5 s timeout, no tail
        assert f.shape[1:] == FRAME and 12 <= f.shape[0] <= 17, (p.name, f.shape)
        assert f[:, :, VIEW[1] :].std() > 5.0  # the wrist half shows the scene


def test_several_latencies_name_the_total(tmp_path: Path) -> None:
    vid = tmp_path / "vid"
    extra = ("--episodes", "1", "--sweep-total", "0.2,0.4", "--video", str(vid))
    assert _eval(tmp_path / "ev", *extra, modes="vlash") == 0
    names = sorted(p.name for p in vid.iterdir())
    assert names == [
        "carrot_handover_vlash_d200ms_seed5.mp4",
        "carrot_handover_vlash_d400ms_seed5.mp4",
    ]


@pytest.fixture(scope="module")
def painted_bundle(tmp_path_factory) -> Path:
    """A bundle whose f2f_ap checkpoint paints the flow of a Flow2Future checkpoint (both
    untrained, tiny)."""
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("bundle")
    f2f = root / "flow2future"
    model = Flow2Future(CPU, flow_scale=4.0)
    with torch.no_grad():  # every vector valid and long, so the paint shows
        model.kp_head[-1].bias[2:5] = torch.tensor([0.5, 0.5, 20.0])
    save_flow2future(f2f, model, record_size=(96, 96))
    flow = {
        "source": "flow2future",
        "flow2future": str(f2f),
        "flow2future_sha256": dir_digest(f2f),
        "painter": flow_paint.PAINTER,
        "style": "pink",
        "num_keypoints": 4,
        "keypoint_selection": flow_paint.KEYPOINT_SELECTION,
    }
    bundle = root / "bundle"
    _tiny_checkpoint(bundle, "f2f_ap", flow)
    return bundle


def test_f2f_video_shows_the_painted_future(tmp_path: Path, painted_bundle: Path) -> None:
    torch.set_num_threads(1)
    pol = str(painted_bundle)
    assert _eval(tmp_path / "plain", "--episodes", "1", policy=pol, modes="f2f") == 0
    on, off = tmp_path / "on", tmp_path / "off"
    extra = ("--episodes", "1", "--video", str(on))
    assert _eval(tmp_path / "a", *extra, policy=pol, modes="f2f") == 0
    extra = ("--episodes", "1", "--video", str(off), "--no-video-flow")
    assert _eval(tmp_path / "b", *extra, policy=pol, modes="f2f") == 0
    assert _rows(tmp_path / "plain") == _rows(tmp_path / "a") == _rows(tmp_path / "b")
    name = "carrot_handover_f2f_seed5.mp4"
    fa, fb = _frames(on / name), _frames(off / name)
    assert fa.shape == fb.shape and fa.shape[1:] == FRAME
    third = np.abs(fa[:, :, : VIEW[1]].astype(int) - fb[:, :, : VIEW[1]]).mean()
    assert third < 2.0  # the same episode (up to the codec)

    # once the policy has run (frames 8 on, with a margin), the wrist view is ô(t+H): the newest
    # frame the policy saw with the predicted flow painted on it (pink: red and blue well
    # above green), where --no-video-flow shows o(t) (grey floor, black fingers, the carrot)
    def painted(f: np.ndarray) -> np.ndarray:
        r, g, b = np.moveaxis(f[8:, :, VIEW[1] :].astype(int), -1, 0)
        return ((r - g > 80) & (b - g > 40)).mean(axis=(1, 2))

    assert painted(fa).min() > 0.002 and painted(fb).max() < 0.0005, (painted(fa), painted(fb))


@pytest.mark.usefixtures("ray_instance")
def test_each_ray_worker_writes_its_episodes_videos(tmp_path: Path) -> None:
    assert _eval(tmp_path / "serial", "--episodes", "2", modes="vlash") == 0
    vid = tmp_path / "vid"
    extra = ("--episodes", "2", "--workers", "2", "--video", str(vid))
    assert _eval(tmp_path / "ray", *extra, modes="vlash") == 0
    assert _rows(tmp_path / "serial") == _rows(tmp_path / "ray")
    names = sorted(p.name for p in vid.iterdir())
    assert names == ["carrot_handover_vlash_seed5.mp4", "carrot_handover_vlash_seed6.mp4"]
    for p in vid.iterdir():
        assert _frames(p).shape[1:] == FRAME
