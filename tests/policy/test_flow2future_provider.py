"""Flow2FutureProvider: ô(t+H) from the image history, painted, with the predicted flow."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from legs_f2f.runtime.flow2future_provider import Flow2FutureProvider, Flow2FutureProviderError
from legs_f2f.runtime.obs_buffer import Frame, ObservationBuffer
from legs_f2f.runtime.policy_interface import FutureObservationProvider
from policy.flow2future.checkpoint import save_flow2future
from policy.flow2future.config import CPU
from policy.flow2future.model import Flow2Future
from policy.flow2future.paint import paint


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("ckpt")
    save_flow2future(out, Flow2Future(CPU, flow_scale=4.0), record_size=(96, 96))
    return out


def _window(n: int, images: bool = True):
    rng = np.random.default_rng(0)
    buf = ObservationBuffer()
    for i in range(n):
        buf.push(
            Frame(
                t_capture=0.1 * i,
                t_arrival=0.1 * i + 0.05,
                T_odom_tcp=np.eye(4),
                gripper_width=0.05,
                image=rng.integers(0, 256, (96, 96, 3), dtype=np.uint8) if images else None,
            )
        )
    return buf.window(10.0, 6)


def test_provider_paints_the_prediction_on_the_newest_image(checkpoint: Path):
    torch.set_num_threads(1)
    prov = Flow2FutureProvider.from_checkpoint(checkpoint)
    assert isinstance(prov, FutureObservationProvider) and prov.n_frames == 6
    win = _window(8)
    fut = prov(win, win.t + 0.4)
    assert fut.source == "predicted" and fut.t == pytest.approx(win.t + 0.4)
    assert fut.image.shape == (96, 96, 3) and fut.image.dtype == np.uint8
    assert fut.keypoints.shape == (4, 2) and fut.flow.shape == (4, 2)
    assert fut.flow_valid.shape == (4,) and not fut.objects and not fut.privileged
    pred = prov.predictor.predict(win.images[-6:])
    np.testing.assert_allclose(fut.flow, pred.flow[0])
    want = paint(win.images[-1], pred.keypoints[0], pred.flow[0], valid=pred.valid[0])
    np.testing.assert_array_equal(fut.image, want)


def test_provider_refuses_what_it_cannot_predict_from(checkpoint: Path):
    prov = Flow2FutureProvider.from_checkpoint(checkpoint)
    win = _window(8)
    with pytest.raises(Flow2FutureProviderError, match="ahead"):
        prov(win, win.t + 1.0)
    with pytest.raises(Flow2FutureProviderError, match="no images"):
        prov(_window(8, images=False), 1.0)
    with pytest.raises(Flow2FutureProviderError, match="style"):
        Flow2FutureProvider(prov.predictor, style="blue")
