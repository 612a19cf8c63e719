"""A labeller's phase tolerance: the handover expert moves in from farther off the pre-grasp."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.experts import ExpertConfig, ExpertConfigError, make_expert
from legs_f2f.experts.handover import AT, Phase
from legs_f2f.runtime.planners import _SceneView
from legs_f2f.scenes import SCENES
from legs_f2f.scenes.human_hand import HandPhase
from wbc.se3 import make_T


def _plan_from(off: float, tolerance: float) -> tuple[object, np.ndarray, np.ndarray]:
    """The carrot expert's phase and plan from a tcp ``off`` [m] beside its pre-grasp."""
    cfg = SCENES["carrot_handover"].config_cls()
    ex = make_expert("carrot_handover", ExpertConfig(phase_tolerance=tolerance))
    T_obj = make_T(np.eye(3), np.array([0.5, 0.0, 0.45]))  # held still at a handover point
    g0 = ex.grasp_point(T_obj)
    pre = g0 - ex.standoff * ex.rotation[:, 2]
    T_tcp = make_T(ex.rotation, pre + np.array([0.0, off, 0.0]))
    view = _SceneView("carrot_handover", cfg, 1.0, T_obj, np.zeros(6), T_tcp, {})
    ex.reset(view)
    _, T, _ = ex.plan(view, 1.0, T_tcp)
    return ex.phase, T[-1, :3, 3], g0


def test_a_wider_tolerance_moves_in_from_a_hover_the_demonstrations_would_not() -> None:
    off = 3 * AT  # 3.6 cm off the pre-grasp: outside the demonstrations' 2 AT
    phase, end, g0 = _plan_from(off, 1.0)
    assert phase == Phase.TRACK and np.linalg.norm(end - g0) > 0.05  # stays behind
    phase, end, g0 = _plan_from(off, 2.0)
    assert phase == Phase.REACH and np.linalg.norm(end - g0) < 0.01  # on the grasp point
    with pytest.raises(ExpertConfigError, match="phase_tolerance"):
        ExpertConfig(phase_tolerance=0.5)


def test_a_planned_close_shuts_the_fingers_where_the_plan_reaches_the_grasp() -> None:
    from legs_f2f.models.gripper import STROKE

    cfg = SCENES["carrot_handover"].config_cls()
    T_obj = make_T(np.eye(3), np.array([0.5, 0.0, 0.45]))
    widths = {}
    for planned in (False, True):
        ex = make_expert("carrot_handover", ExpertConfig(horizon=16, planned_close=planned))
        g0 = ex.grasp_point(T_obj)
        T_tcp = make_T(ex.rotation, g0 - ex.standoff * ex.rotation[:, 2])  # on the pre-grasp
        view = _SceneView("carrot_handover", cfg, 1.0, T_obj, np.zeros(6), T_tcp, {})
        ex.reset(view)
        _, T, w = ex.plan(view, 1.0, T_tcp)
        assert ex.phase == Phase.REACH
        widths[planned] = w
        d = np.linalg.norm(T[:, :3, 3] - g0, axis=1)
    assert np.all(widths[False] == STROKE)  # the demonstrations' plan: open all the way in
    k = int(np.flatnonzero(widths[True] == 0.0)[0])
    assert 0 < k < 16 and np.all(widths[True][:k] == STROKE) and np.all(widths[True][k:] == 0)
    assert d[k] < AT <= d[k - 1]  # shut from the first point within AT of the grasp
    with pytest.raises(ExpertConfigError, match="planned_close"):
        ExpertConfig(planned_close=1)


def test_an_adopted_grasp_keeps_the_fingers_shut_where_the_learner_holds() -> None:
    from legs_f2f.models.gripper import STROKE

    cfg = SCENES["carrot_handover"].config_cls()
    T_obj = make_T(np.eye(3), np.array([0.5, 0.0, 0.45]))
    for adopt in (False, True):
        ex = make_expert("carrot_handover", ExpertConfig(adopt_grasp=adopt))
        g0 = ex.grasp_point(T_obj)
        T_tcp = make_T(ex.rotation, g0 + np.array([0.0, 0.015, 0.0]))  # 1.5 cm off, holding
        view = _SceneView(
            "carrot_handover",
            cfg,
            1.0,
            T_obj,
            np.zeros(6),
            T_tcp,
            {"holding": True, "hand_phase": HandPhase.OFFER},
        )
        ex.reset(view)
        _, T, w = ex.plan(view, 1.0, T_tcp)
        if not adopt:  # the demonstrations' expert: not its grasp, so "open, go round"
            assert ex.phase == Phase.TRACK and np.all(w == STROKE)
        else:  # the learner's grasp is kept, where it is
            assert ex.phase == Phase.CLOSE and np.all(w == 0.0)
            np.testing.assert_allclose(T[:, :3, 3], np.tile(T_tcp[:3, 3], (len(T), 1)), atol=1e-9)
    with pytest.raises(ExpertConfigError, match="adopt_grasp"):
        ExpertConfig(adopt_grasp="yes")


def test_regrasp_gives_up_a_close_that_holds_nothing() -> None:
    """A learner shut its fingers 1 cm in front of the carrot (holding nothing): the labeller
    with ``regrasp`` opens them and backs off to approach again; without it, and before the
    fingers have had CLOSE_WAIT_S to shut, it keeps them shut."""
    from legs_f2f.experts.handover import CLOSE_WAIT_S
    from legs_f2f.models.gripper import STROKE

    cfg = SCENES["carrot_handover"].config_cls()
    T_obj = make_T(np.eye(3), np.array([0.5, 0.0, 0.45]))
    for regrasp, dt, again in (
        (False, 1.0, False),
        (True, 0.5 * CLOSE_WAIT_S, False),
        (True, 1.0, True),
    ):
        ex = make_expert("carrot_handover", ExpertConfig(regrasp=regrasp))
        g0 = ex.grasp_point(T_obj)
        T_tcp = make_T(ex.rotation, g0 - 0.01 * ex.rotation[:, 2])  # 1 cm short
        priv = {"holding": False, "hand_phase": HandPhase.OFFER}
        view = _SceneView("carrot_handover", cfg, 1.0, T_obj, np.zeros(6), T_tcp, priv)
        ex.reset(view)
        ex.plan(view, 1.0, T_tcp)
        ex.phase, ex._t_closed = Phase.CLOSE, 1.0  # it closed here at t = 1 s
        t = 1.0 + dt
        view = _SceneView("carrot_handover", cfg, t, T_obj, np.zeros(6), T_tcp, priv)
        _, T, w = ex.plan(view, t, T_tcp)
        if again:
            assert ex.phase in (Phase.TRACK, Phase.REACH) and w[0] == STROKE
            pre = g0 - ex.standoff * ex.rotation[:, 2]
            assert np.linalg.norm(T[-1, :3, 3] - pre) < np.linalg.norm(T_tcp[:3, 3] - pre)
        else:
            assert ex.phase == Phase.CLOSE and np.all(w == 0.0)
    with pytest.raises(ExpertConfigError, match="regrasp"):
        ExpertConfig(regrasp=1)
