"""legs_f2f.runtime.action_queue: stamps, stale actions never sent, aggregation, s(t+H)."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.runtime.action_queue import ActionQueue, ActionQueueError, stamp
from wbc import se3


def _poses(ts: np.ndarray, x0: float = 0.0) -> np.ndarray:
    tf = np.tile(np.eye(4), (len(ts), 1, 1))
    tf[:, 0, 3] = x0 + ts  # x encodes the stamp
    for i, t in enumerate(ts):
        tf[i, :3, :3] = se3.rot_z(0.3 * t)
    return tf


def test_stamps() -> None:
    np.testing.assert_allclose(stamp(1.0, 4, 0.1, 0), [1.0, 1.1, 1.2, 1.3])
    np.testing.assert_allclose(stamp(1.0, 3, 0.1, 4), [1.4, 1.5, 1.6])
    with pytest.raises(ActionQueueError, match="chunk length"):
        stamp(0.0, 0, 0.1)
    with pytest.raises(ActionQueueError, match="interval"):
        stamp(0.0, 3, -0.1)


def test_naive_async_discards_first_h() -> None:
    """Paper latency: obs at t = 1.0, effect at 1.375, H = 4: a_0..a_3 are stale."""
    q = ActionQueue()
    ts = stamp(1.0, 16, 0.1, 0)
    rep = q.insert(ts, _poses(ts), np.full(16, 0.05), now=1.375)
    assert rep.stale == 4 and rep.received == 16 and rep.added == 12
    assert rep.chunk.timestamps[0] == pytest.approx(1.4)
    # future-state modes stamp from t + H: nothing is stale
    q2 = ActionQueue()
    ts2 = stamp(1.0, 16, 0.1, 4)
    assert q2.insert(ts2, _poses(ts2), np.full(16, 0.05), now=1.375).stale == 0


def test_never_sends_a_stale_action_random_arrivals() -> None:
    rng = np.random.default_rng(0)
    q = ActionQueue(aggregation="weighted")
    t_obs = 0.0
    for _ in range(200):
        t_obs += 0.1 * rng.integers(1, 4)
        ts = stamp(t_obs, 8, 0.1, int(rng.integers(0, 3)))
        now = t_obs + rng.uniform(0.0, 0.9)
        q.insert(ts, _poses(ts), np.full(8, 0.04), now=now)
        t_pending, _, _ = q.pending(now)
        assert np.all(t_pending >= now)
    assert len(q.sent) > 50
    for now, sent in q.sent:
        assert sent.min() >= now


def test_wholly_stale_chunk_sends_nothing() -> None:
    q = ActionQueue()
    ts = stamp(0.0, 4, 0.1)
    rep = q.insert(ts, _poses(ts), np.zeros(4), now=0.5)
    assert rep.chunk is None and rep.stale == 4 and q.sent == []


def test_latest_replaces_and_keeps_the_running_prefix() -> None:
    q = ActionQueue()
    ts = stamp(0.0, 10, 0.1)
    q.insert(ts, _poses(ts), np.full(10, 0.02), now=0.0)
    new = stamp(0.5, 3, 0.1)
    rep = q.insert(new, _poses(new, x0=10.0), np.full(3, 0.07), now=0.3)
    assert rep.aggregated == 3 and rep.added == 0
    t, tf, g = q.pending(0.3)
    np.testing.assert_allclose(t, [0.3, 0.4, 0.5, 0.6, 0.7])
    np.testing.assert_allclose(tf[:2, 0, 3], [0.3, 0.4])  # old, before the new chunk starts
    np.testing.assert_allclose(tf[2:, 0, 3], 10.0 + new)  # new replaces old
    np.testing.assert_allclose(g, [0.02, 0.02, 0.07, 0.07, 0.07])
    # the old tail beyond the new chunk is dropped (LeRobot semantics)
    assert q.timestamps.max() == pytest.approx(0.7)


def test_weighted_average() -> None:
    q = ActionQueue(aggregation="weighted", weight_new=0.7)
    ts = stamp(0.0, 10, 0.1)
    q.insert(ts, _poses(ts), np.full(10, 0.0), now=0.0)
    new = stamp(0.5, 8, 0.1)
    tf_new = _poses(new, x0=1.0)
    tf_new[:, :3, :3] = se3.rot_z(0.3 * 0.5 + 1.0)[None]
    rep = q.insert(new, tf_new, np.full(8, 0.1), now=0.5)
    assert rep.aggregated == 5 and rep.added == 3  # 0.5..0.9 overlap, 1.0..1.2 new
    t, tf, g = q.pending(0.5)
    np.testing.assert_allclose(tf[:5, 0, 3], new[:5] + 0.7)  # 0.3·t + 0.7·(1 + t)
    np.testing.assert_allclose(tf[5:, 0, 3], new[5:] + 1.0)
    np.testing.assert_allclose(g[:5], 0.07)
    ang = se3.mat_to_rpy(tf[0, :3, :3])[2]
    assert ang == pytest.approx(0.3 * 0.5 + 0.7, abs=1e-9)  # slerp 70 % of the way


def test_state_at_interpolates_and_holds() -> None:
    q = ActionQueue()
    assert q.state_at(1.0) is None
    ts = stamp(1.0, 5, 0.1)
    q.insert(ts, _poses(ts), np.linspace(0.0, 0.04, 5), now=1.0)
    T, g = q.state_at(1.25)
    assert T[0, 3] == pytest.approx(1.25) and g == pytest.approx(0.025)
    assert se3.mat_to_rpy(T[:3, :3])[2] == pytest.approx(0.3 * 1.25)
    assert q.state_at(9.0)[0][0, 3] == pytest.approx(1.4)
    assert q.state_at(0.0)[0][0, 3] == pytest.approx(1.0)


def test_bad_input() -> None:
    with pytest.raises(ActionQueueError, match="aggregation"):
        ActionQueue(aggregation="median")
    q = ActionQueue()
    with pytest.raises(ActionQueueError, match="increasing"):
        q.insert(np.array([0.2, 0.1]), np.tile(np.eye(4), (2, 1, 1)), np.zeros(2), now=0.0)
    with pytest.raises(ActionQueueError, match="shapes"):
        q.insert(np.array([0.1, 0.2]), np.tile(np.eye(4), (3, 1, 1)), np.zeros(2), now=0.0)
