"""Every scene can be learned from the wrist camera: the target shows before the expert
moves on it, it stays in view, and the expert does not end ``unstable`` under latency."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from legs_f2f.data.scene_checks import (
    SceneCheckError,
    ViewCheckConfig,
    ViewEpisode,
    judge_views,
    record_view,
    unstable_rate,
)
from legs_f2f.experts import make_expert
from legs_f2f.experts.gaze import in_wrist_view
from legs_f2f.scenes import SCENES, make_scene
from wbc.se3 import make_T

# the smallest in-view fraction of each scene's episodes, with a margin under what 20 seeds
# give (the target leaves the view while carried away, or hides behind the fingers)
MIN_IN_VIEW = {
    "carrot_handover": 0.8,
    "tape_measure_hold": 0.8,
    "hammer_handover": 0.6,
    "pullback_car": 0.5,
    "moving_banana": 0.5,
    "rolling_bottle": 0.7,
}
# the handovers' episodes are long and their target is in view from the first frame
SEEDS = {"carrot_handover": (0, 1), "tape_measure_hold": (0, 1)}


def _episode(seed: int, tcp: np.ndarray, pixels: list[int]) -> ViewEpisode:
    n = len(pixels)
    return ViewEpisode(
        seed=seed,
        success=True,
        failure=None,
        t=0.1 * np.arange(n),
        tcp=np.asarray(tcp, float),
        pixels=np.array(pixels),
    )


def test_judge_views_catches_a_move_before_the_target_shows() -> None:
    n = 6
    still = np.zeros((n, 3))
    left, right = still.copy(), still.copy()
    left[1:, 1] = np.linspace(0.05, 0.25, n - 1)  # moves towards a side it cannot see yet
    right[1:, 1] = -left[1:, 1]
    search = still.copy()
    search[:, 2] = np.linspace(0.0, 0.3, n)  # the same climb in every episode
    eps = [
        _episode(0, left, [0, 0, 0, 9, 9, 9]),
        _episode(1, right, [0, 0, 0, 0, 9, 9]),
        _episode(2, still, [0, 0, 6, 9, 9, 9]),
    ]
    v = judge_views(eps)
    assert [x.ok for x in v] == [False, False, True]
    assert v[0].move_frame == 1 and v[0].seen_frame == 3 and v[2].move_frame is None
    np.testing.assert_allclose([x.in_view for x in v], [0.5, 2 / 6, 4 / 6])
    # never sees it and never moves: nothing was done on what the camera did not show
    v = judge_views([_episode(3, still, [0] * n), _episode(4, still, [0] * n)])
    assert all(x.ok and x.seen_frame is None and x.in_view == 0.0 for x in v)
    # a motion shared by every unseeing episode is not a move on the target; after the
    # target shows, the episode may go its own way
    climb = [search + np.array([0.0, 0.0, 0.0]) for _ in range(3)]
    climb[0][3:, 0] += 0.2  # moves off after seeing at frame 2
    v = judge_views([_episode(i, c, [0, 0, 9 * (i == 0), 9, 9, 9]) for i, c in enumerate(climb)])
    assert all(x.ok for x in v)
    # a visible blob under min_pixels does not count as seen
    v = judge_views([_episode(0, left, [4] * n), _episode(1, right, [4] * n)])
    assert not any(x.ok for x in v)
    with pytest.raises(SceneCheckError, match="no episodes"):
        judge_views([])
    with pytest.raises(SceneCheckError, match="min_pixels"):
        ViewCheckConfig(min_pixels=0)


def test_in_wrist_view_is_the_cameras_frustum() -> None:
    from legs_f2f.models.gripper import T_TCP_CAM
    from legs_f2f.scenes.base import R_TOP_DOWN

    T = make_T(R_TOP_DOWN, np.array([0.0, 0.0, 1.0]))
    cam = (T @ T_TCP_CAM)[:3, 3]
    assert in_wrist_view(T, cam + np.array([0.0, 0.0, -0.5]))  # straight ahead of the lens
    assert not in_wrist_view(T, cam + np.array([0.0, 0.0, 0.5]))  # behind it
    # 90° field of view: 0.5 m deep, the border is 0.5 m to the side; the margin keeps 10 %
    assert in_wrist_view(T, cam + np.array([0.0, 0.44, -0.5]))
    assert not in_wrist_view(T, cam + np.array([0.0, 0.46, -0.5]))
    assert in_wrist_view(T, cam + np.array([0.0, 0.46, -0.5]), margin=0.0)


@pytest.mark.parametrize("name", list(SCENES))
def test_the_target_shows_before_the_expert_moves_on_it(name: str) -> None:
    """On a few seeds (the benchmark runs 20: benchmarks/scene_checks.py), the floating
    gripper's expert does not leave its common motion before the target covers 5 px of the
    96² wrist view, the target stays in view, and the expert still succeeds."""
    scene = make_scene(name, robot="gripper")
    try:
        expert = make_expert(name)
        eps = [record_view(scene, expert, s) for s in SEEDS.get(name, (0, 1, 2))]
    finally:
        scene.close()
    v = judge_views(eps)
    assert all(x.ok for x in v), [(x.seed, x.seen_frame, x.move_frame) for x in v]
    assert np.mean([x.in_view for x in v]) >= MIN_IN_VIEW[name]
    assert all(e.success for e in eps), [(e.seed, e.failure) for e in eps]


def test_the_held_carrot_no_longer_spins_up_under_latency() -> None:
    """Seeds that ended ``unstable`` at the paper's latency before the grip held the carrot's
    orientation (the palm rolled it in the hand up to the 50 rad/s divergence check)."""
    scene = make_scene("carrot_handover", robot="gripper")
    try:
        u = unstable_rate(scene, (5000, 5008), modes=("naive_async",))
    finally:
        scene.close()
    assert u["unstable"] == 0, u["unstable_seeds"]
    assert u["success_rate"]["naive_async"] == 1.0


@pytest.mark.parametrize("name", [n for n in SCENES if n != "carrot_handover"])
def test_no_unstable_ending_under_latency(name: str) -> None:
    scene = make_scene(name, robot="gripper")
    try:
        u = unstable_rate(scene, (5000,), modes=("naive_async",))
    finally:
        scene.close()
    assert u["unstable"] == 0, u["unstable_seeds"]
