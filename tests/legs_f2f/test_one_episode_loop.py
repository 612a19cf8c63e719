"""The zero-latency episode is the runtime's loop: the live expert plans at the tick of its
frame and its chunks reach the controller bit for bit; a live expert refuses latency."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.episode import LIVE_MODE, ZERO_LATENCY, EpisodeError, LiveExpert
from legs_f2f.experts import make_expert
from legs_f2f.runtime.latency import LatencyModel
from legs_f2f.runtime.modes import Mode, ModeConfig
from legs_f2f.runtime.runner import AsyncRunner
from legs_f2f.scenes import make_scene


class _Recording:
    """The carrot expert, keeping every chunk it returns (and when it was asked)."""

    def __init__(self) -> None:
        self.expert = make_expert("carrot_handover")
        self.asked: list[tuple[float, object]] = []

    @property
    def period_s(self) -> float:
        return self.expert.period_s

    def reset(self, scene, **kwargs) -> None:  # noqa: ANN001, ANN003
        self.expert.reset(scene, **kwargs)

    def act(self, t: float):  # noqa: ANN201
        chunk = self.expert.act(t)
        self.asked.append((t, chunk))
        return chunk


def test_zero_latency_runtime_hands_down_the_live_experts_chunks_verbatim() -> None:
    scene = make_scene("carrot_handover", robot="gripper")
    try:
        expert = _Recording()
        mode = Mode(ModeConfig(name=LIVE_MODE, dt=expert.period_s), ZERO_LATENCY)
        runner = AsyncRunner(scene, LiveExpert(scene, expert), mode)
        sent: list[tuple[float, object]] = []
        r = runner.run(3, on_update=lambda t, ch: sent.append((t, ch)))
    finally:
        scene.close()
    assert r.evaluation.success
    assert len(sent) == len(expert.asked) == r.stats.chunks > 10
    for (t_ask, mine), (t_sent, ch) in zip(expert.asked, sent, strict=True):
        assert t_sent == t_ask == ch.timestamps[0]  # planned and executed in the same tick
        assert np.array_equal(ch.timestamps, mine.timestamps)
        assert np.array_equal(ch.T_odom_tcp, mine.T_odom_tcp)
        assert np.array_equal(ch.gripper_width, mine.gripper_width)
    ts = np.array([t for t, _ in sent])
    assert np.allclose(np.diff(ts), expert.period_s, atol=1e-9)
    assert r.stats.actions_stale == 0


def test_a_live_expert_refuses_a_latency() -> None:
    scene = make_scene("carrot_handover", robot="gripper")
    try:
        live = LiveExpert(scene, make_expert("carrot_handover"))
        latency = LatencyModel(obs=0.1, inference=0.0, controller=0.0)
        mode = Mode(ModeConfig(name="naive_async"), latency)
        with pytest.raises(EpisodeError, match="zero latency"):
            AsyncRunner(scene, live, mode).run(0)
    finally:
        scene.close()
