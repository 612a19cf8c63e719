"""Flow errors against labels: keypoint matching, endpoint error, validity precision.

Predicted keypoints are not the labels' keypoints, so each label keypoint is matched to one
predicted keypoint first: the permutation of the K predictions that minimises the summed
start-point distance to the tracked label keypoints (exhaustive for K <= 6, greedy above).
Then, over valid labels::

    EPE (learned)       |flow_pred[match] − flow_label|
    EPE (zero flow)     |flow_label|
    EPE (const. vel.)   |flow_cv − flow_label|        (flow_cv from the labels' own keypoints)
    start error         |kp_pred[match] − kp_label|

and the validity precision is, over all matched pairs, (predicted valid and label valid) /
(predicted valid). Every quantity is in the pixels the arrays are given in.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np


def match(pred_kp: np.ndarray, gt_kp: np.ndarray, gt_mask: np.ndarray) -> np.ndarray:
    """(B, K) index of the prediction matched to each label keypoint.

    Args:
        pred_kp: (B, K, 2).
        gt_kp: (B, K, 2).
        gt_mask: (B, K) bool, label keypoints that take part (tracked).
    """
    b, k = gt_mask.shape
    if pred_kp.shape != (b, k, 2) or gt_kp.shape != (b, k, 2):
        raise ValueError(f"need (B, K, 2) keypoints, got {pred_kp.shape} and {gt_kp.shape}")
    d = np.linalg.norm(gt_kp[:, :, None] - pred_kp[:, None], axis=-1)  # (B, K_gt, K_pred)
    d = np.where(gt_mask[..., None], d, 0.0)
    if k <= 6:
        perms = np.array(list(itertools.permutations(range(k))))  # (P, K)
        cost = d[:, np.arange(k)[None], perms].sum(-1)  # (B, P)
        return perms[cost.argmin(1)]
    out = np.zeros((b, k), dtype=np.int64)
    for i in range(b):
        free = set(range(k))
        for g in np.argsort(d[i].min(1)):
            j = min(free, key=lambda p: d[i, g, p])
            out[i, g] = j
            free.remove(j)
    return out


@dataclass
class FlowErrors:
    """Accumulates errors over batches (see the module docstring)."""

    learned: list[np.ndarray] = field(default_factory=list)
    zero: list[np.ndarray] = field(default_factory=list)
    cv: list[np.ndarray] = field(default_factory=list)
    start: list[np.ndarray] = field(default_factory=list)
    true_pos: int = 0
    pred_pos: int = 0
    samples: int = 0

    def add(
        self,
        *,
        pred_kp: np.ndarray,
        pred_flow: np.ndarray,
        pred_valid: np.ndarray,
        gt_kp: np.ndarray,
        gt_flow: np.ndarray,
        gt_valid: np.ndarray,
        gt_tracked: np.ndarray,
        cv_flow: np.ndarray,
    ) -> None:
        """Add a batch: (B, K, 2) keypoints / flows, (B, K) bool masks."""
        m = match(pred_kp, gt_kp, gt_tracked)
        rows = np.arange(m.shape[0])[:, None]
        pk, pf, pv = pred_kp[rows, m], pred_flow[rows, m], pred_valid[rows, m]
        v = gt_valid
        self.learned.append(np.linalg.norm(pf - gt_flow, axis=-1)[v])
        self.zero.append(np.linalg.norm(gt_flow, axis=-1)[v])
        self.cv.append(np.linalg.norm(cv_flow - gt_flow, axis=-1)[v])
        self.start.append(np.linalg.norm(pk - gt_kp, axis=-1)[v])
        self.true_pos += int((pv & v).sum())
        self.pred_pos += int(pv.sum())
        self.samples += int(v.any(1).sum())

    def summary(self) -> dict[str, object]:
        """Means [px] and counts."""

        def mean(xs: list[np.ndarray]) -> float | None:
            x = np.concatenate(xs) if xs else np.zeros(0)
            return float(x.mean()) if x.size else None

        n = int(sum(x.size for x in self.learned))
        return {
            "samples": self.samples,
            "labels": n,
            "epe_px": {
                "learned": mean(self.learned),
                "zero_flow": mean(self.zero),
                "constant_velocity": mean(self.cv),
            },
            "start_err_px": mean(self.start),
            "valid_precision": self.true_pos / self.pred_pos if self.pred_pos else None,
        }


__all__ = ["FlowErrors", "match"]
