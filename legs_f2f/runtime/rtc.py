"""Real-time chunking (Black, Galliker, Levine 2025): soft prefix weights and guidance.

While chunk A executes, chunk B is generated from an observation at t_obs. Its first ``d``
actions (the inference delay, H steps) will run before B arrives, so they are frozen to A;
the rest of the overlap with A is guided towards A with weights that decay exponentially;
the tail beyond A is free (eq. 5 of the paper, with ``H − s`` = the overlap)::

    index i:   0 … d-1 | d … … … … overlap-1 | overlap … N-1
    W_i:       1       | c·(e^c − 1)/(e − 1)  | 0           c = (overlap − i)/(overlap − d + 1)

A diffusion / flow policy uses the weights in its guided sampler (ΠGDM inpainting). A policy
with no sampler (a planner) applies them with :func:`apply_guidance`, the fixed point of
inpainting: ``a_i = W_i·A_i + (1 − W_i)·B_i``.
"""

from __future__ import annotations

import math

import numpy as np

from legs_f2f.runtime.policy_interface import ActionChunk, Guidance
from wbc import se3


def soft_prefix_weights(n: int, d: int, overlap: int) -> np.ndarray:
    """RTC soft mask (N,) for a chunk of ``n`` actions.

    Args:
        n: chunk length N >= 1.
        d: inference delay in steps (frozen prefix), >= 0.
        overlap: new-chunk steps covered by the running chunk, >= 0.

    Returns:
        (n,) weights in [0, 1]: 1 for i < min(d, overlap), the exponential decay for
        d <= i < overlap, 0 from ``overlap`` on.
    """
    for name, v in (("n", n), ("d", d), ("overlap", overlap)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ValueError(f"{name} must be an int >= 0, got {v!r}")
    if n < 1:
        raise ValueError("n must be >= 1")
    w = np.zeros(n)
    overlap = min(int(overlap), n)
    for i in range(overlap):
        if i < d:
            w[i] = 1.0
        else:
            c = (overlap - i) / (overlap - d + 1)
            w[i] = c * (math.exp(c) - 1.0) / (math.e - 1.0)
    return w


def apply_guidance(chunk: ActionChunk, guidance: Guidance | None) -> ActionChunk:
    """Blend a planned chunk towards the running one: ``W·A + (1 − W)·B`` (rotations by slerp).

    Returns ``chunk`` unchanged when ``guidance`` is None.
    """
    if guidance is None:
        return chunk
    n = len(chunk)
    w = np.asarray(guidance.weights, dtype=float)
    if w.shape != (n,) or guidance.T_odom_tcp.shape != (n, 4, 4):
        raise ValueError(f"guidance for {w.shape} actions, chunk has {n}")
    tf = np.array(chunk.T_odom_tcp)
    g = np.array(chunk.gripper_width)
    for i in np.flatnonzero(w > 0.0):
        a = guidance.T_odom_tcp[i]
        tf[i, :3, 3] = w[i] * a[:3, 3] + (1.0 - w[i]) * tf[i, :3, 3]
        tf[i, :3, :3] = se3.so3_slerp(tf[i, :3, :3], a[:3, :3], float(w[i]))
        g[i] = w[i] * guidance.gripper_width[i] + (1.0 - w[i]) * g[i]
    return ActionChunk(T_odom_tcp=tf, gripper_width=np.maximum(g, 0.0))
