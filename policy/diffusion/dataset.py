"""Demonstration stores -> training samples of every variant, with the frozen parts cached.

A store is a zarr replay buffer in UMI's layout (``data/<key>`` (N, …), ``meta/episode_ends``).
For a sample at step t of an episode [s, e) (indices clipped into the episode, as Diffusion
Policy pads)::

    frames     t-To+1 … t            real o(·) or painted ô(·+H) (o(j) + flow j → j+H)
    proprio    t-Tp+1 … t            T_anchor_j = inv(T_anchor) T_j as [p, rot6d] + width_j,
                                     then inv(T_start) T_anchor + width_t (UMI's wrt_start:
                                     where the chunk starts, from the episode's first pose)
    anchor     t (s(t)) or t+H (s(t+H), the demonstrated pose H steps later)
    actions    t+off … t+off+N-1     inv(T_anchor) T_k as [p, rot6d] + commanded width_k
    future     t+H                   the real o(t+H) (target of the flow-contrastive loss)

A relabelled (DAgger) store also has ``expert_chunk`` (N, L, 10), the expert's plan from each
step's measured pose (:mod:`legs_f2f.data.dagger`): there the gripper was driven by a learner,
so the recorded motion is not a demonstration, and a step's actions are the plan's points
off … off+N-1 instead, with the s(t+H) anchor the plan's point H. A store whose learner was
future-anchored also has ``expert_future`` (N, H+1+L, 10): point H is the s(t+H) the runtime
gave that learner (from its own running command), points H+1 … the expert's plan from there
(from t+H on); a future-anchored variant of the same H takes its anchor and targets from it.

Every frame goes through the frozen stem once (real and painted), and the features stay in
memory as fp16; batches are then index lookups. Batches hold ``steps_per_episode`` time steps
of each of ``B / steps_per_episode`` episodes, so the contrastive loss's temporal mask has
pairs of one episode to act on.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from policy import rot6d
from policy.data.store_version import check_store_version
from policy.diffusion.config import ArchConfig, VariantConfig
from policy.diffusion.encoder import preprocess_images

GRIPPER_TARGET_KEY = "action_gripper_width"  # the commanded width, not the measured one
KEYS = (
    "camera0_rgb",
    "robot0_eef_pos",
    "robot0_eef_rot_axis_angle",
    "robot0_gripper_width",
)
FLOW_KEYS = ("flow_keypoints", "flow", "flow_valid")


class DatasetError(ValueError):
    """A store that cannot be trained on (missing keys, too few episodes, …)."""


class StoreReader:
    """Read-only access to a replay-buffer store: ``attrs``, ``episode_ends``, ``get(key)``.

    Only committed episodes (up to the last entry of ``meta/episode_ends``) are read.
    """

    def __init__(self, path: str | Path) -> None:
        import zarr

        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"store {self.path} does not exist")
        try:
            self._root = zarr.open_group(str(self.path), mode="r")
            ends = np.asarray(self._root["meta"]["episode_ends"][:], dtype=np.int64)
        except (KeyError, FileNotFoundError, ValueError) as e:
            raise DatasetError(f"{self.path} is not a replay buffer: {e}") from None
        ends = ends[ends > 0] if ends.size and ends[-1] == 0 else ends
        self.episode_ends = ends
        self.attrs = dict(self._root.attrs)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self._root["data"].keys())

    def get(self, key: str) -> np.ndarray:
        if key not in self._root["data"]:
            raise DatasetError(f"{self.path} has no data/{key}; it has {', '.join(self.keys)}")
        n = int(self.episode_ends[-1]) if self.episode_ends.size else 0
        return np.asarray(self._root["data"][key][:n])


@dataclass(frozen=True, kw_only=True)
class DataConfig:
    """Which episodes train, which validate.

    Attributes:
        val_episodes: the last this many episodes of every store are held out (None:
            10 % of each store, at least 1).
        gripper_key: the gripper target (the commanded width).
        max_episodes: use at most this many episodes of each store (None: all).
    """

    val_episodes: int | None = None
    gripper_key: str = GRIPPER_TARGET_KEY
    max_episodes: int | None = None

    def __post_init__(self) -> None:
        if self.val_episodes is not None and (
            isinstance(self.val_episodes, bool)
            or not isinstance(self.val_episodes, int)
            or self.val_episodes < 1
        ):
            raise DatasetError(f"val_episodes must be an int >= 1, got {self.val_episodes!r}")
        if self.max_episodes is not None and (
            not isinstance(self.max_episodes, int) or self.max_episodes < 2
        ):
            raise DatasetError(f"max_episodes must be an int >= 2, got {self.max_episodes!r}")


@dataclass(kw_only=True)
class Episodes:
    """Every frame of the loaded stores, concatenated (N frames, E episodes).

    Attributes:
        images: (N, H, W, 3) uint8.
        T: (N, 4, 4) tcp poses in the store's frame.
        width: (N,) measured gripper width [m].
        width_cmd: (N,) commanded gripper width [m].
        start, end: (N,) the frame's episode bounds [start, end).
        episode: (N,) global episode id.
        step: (N,) step within its episode.
        split: (N,) bool, True for held-out (validation) frames.
        flow_keypoints, flow: (N, K, 2) [px]; flow_valid (N, K) (the ground-truth labels).
        scenes: the scene of each store.
        digest: sha256 of what was read.
    """

    images: np.ndarray
    T: np.ndarray
    width: np.ndarray
    width_cmd: np.ndarray
    start: np.ndarray
    end: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    split: np.ndarray
    flow_keypoints: np.ndarray | None
    flow: np.ndarray | None
    flow_valid: np.ndarray | None
    object_mask: np.ndarray | None
    gripper_mask: np.ndarray | None
    scenes: list[str]
    digest: str
    expert_chunk: np.ndarray | None = None
    expert_future: np.ndarray | None = None
    future_horizon: np.ndarray | None = None

    @property
    def labelled(self) -> np.ndarray:
        """(N,) bool: the frame's targets come from ``expert_chunk`` (a relabelled store)."""
        if self.expert_chunk is None:
            return np.zeros(len(self), bool)
        return np.isfinite(self.expert_chunk[:, 0, 0])

    def future_labelled(self, horizon: int) -> np.ndarray:
        """(N,) bool: the frame has an ``expert_future`` label of this H."""
        if self.expert_future is None:
            return np.zeros(len(self), bool)
        return (self.future_horizon == horizon) & np.isfinite(self.expert_future[:, 0, 0])

    def __len__(self) -> int:
        return int(self.T.shape[0])


def load_episodes(
    paths: list[str | Path], cfg: DataConfig, *, flow: bool = True, masks: bool = False
) -> Episodes:
    """Read the stores (checking each one's scene version).

    Args:
        paths: store paths.
        cfg: the split.
        flow: also read the ground-truth flow labels.
        masks: also read the object and gripper masks (backbone pretraining).

    Raises:
        DatasetError: a missing key, or a store with fewer than 2 episodes.
        StoreVersionError: a store of an old scene version.
    """
    if not paths:
        raise DatasetError("need at least one --data store")
    h = hashlib.sha256()
    parts: dict[str, list[np.ndarray]] = {}
    scenes: list[str] = []
    ep_base = 0
    for p in paths:
        r = StoreReader(p)
        scenes.append(check_store_version(r.attrs, path=str(p)))
        ends = r.episode_ends
        if cfg.max_episodes is not None:
            ends = ends[: cfg.max_episodes]
        n_ep = len(ends)
        if n_ep < 2:
            raise DatasetError(f"{p} has {n_ep} episodes; need at least 2 (train + validation)")
        n_val = cfg.val_episodes if cfg.val_episodes is not None else max(1, round(0.1 * n_ep))
        if n_val >= n_ep:
            raise DatasetError(f"{p}: {n_val} validation episodes leave none of {n_ep} to train")
        n = int(ends[-1])
        want = list(KEYS) + [cfg.gripper_key]
        want += list(FLOW_KEYS) if flow else []
        want += ["object_mask", "gripper_mask"] if masks else []
        missing = [k for k in want if k not in r.keys]
        if missing:
            raise DatasetError(
                f"{p} lacks {', '.join(missing)} (the commanded gripper width is "
                f"{GRIPPER_TARGET_KEY!r}; recollect the store with the current collector)"
            )
        d = {k: r.get(k)[:n] for k in want}
        for k in ("expert_chunk", "expert_future"):
            if k in r.keys:
                d[k] = r.get(k)[:n]
                h.update(np.ascontiguousarray(d[k]).tobytes())
        if "expert_future" in d and "expert_chunk" not in d:
            raise DatasetError(f"{p} has expert_future labels but no expert_chunk")
        h.update(json.dumps(r.attrs, sort_keys=True, default=str).encode())
        h.update(ends.tobytes())
        for k in ("robot0_eef_pos", cfg.gripper_key):
            h.update(np.ascontiguousarray(d[k]).tobytes())
        starts = np.r_[0, ends[:-1]]
        lens = ends - starts
        ep_local = np.repeat(np.arange(n_ep), lens)
        parts.setdefault("images", []).append(d["camera0_rgb"])
        parts.setdefault("T", []).append(
            rot6d.pose_to_matrix(d["robot0_eef_pos"], d["robot0_eef_rot_axis_angle"])
        )
        parts.setdefault("width", []).append(d["robot0_gripper_width"].reshape(-1))
        parts.setdefault("width_cmd", []).append(d[cfg.gripper_key].reshape(-1))
        off = sum(len(x) for x in parts["T"][:-1])
        parts.setdefault("start", []).append(np.repeat(starts, lens) + off)
        parts.setdefault("end", []).append(np.repeat(ends, lens) + off)
        parts.setdefault("episode", []).append(ep_local + ep_base)
        parts.setdefault("step", []).append(np.arange(n) - np.repeat(starts, lens))
        parts.setdefault("split", []).append(ep_local >= n_ep - n_val)
        parts.setdefault("expert_chunk", []).append(d.get("expert_chunk"))
        parts.setdefault("expert_future", []).append(d.get("expert_future"))
        fh = -1
        if "expert_future" in d:
            fh = future_label_horizon(d["expert_future"].shape[1], d["expert_chunk"].shape[1])
        parts.setdefault("future_horizon", []).append(np.full(n, fh))
        if flow:
            for k in FLOW_KEYS:
                parts.setdefault(k, []).append(d[k])
        if masks:
            for k in ("object_mask", "gripper_mask"):
                parts.setdefault(k, []).append(d[k])
        ep_base += n_ep
    labels = {k: parts.pop(k) for k in ("expert_chunk", "expert_future")}
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    stacked = {k: _stack_labels(v, parts["T"]) for k, v in labels.items()}
    return Episodes(
        images=cat["images"],
        T=cat["T"],
        width=cat["width"].astype(np.float64),
        width_cmd=cat["width_cmd"].astype(np.float64),
        start=cat["start"],
        end=cat["end"],
        episode=cat["episode"],
        step=cat["step"],
        split=cat["split"],
        flow_keypoints=cat.get("flow_keypoints"),
        flow=cat.get("flow"),
        flow_valid=cat.get("flow_valid"),
        object_mask=cat.get("object_mask"),
        gripper_mask=cat.get("gripper_mask"),
        scenes=scenes,
        digest=h.hexdigest(),
        expert_chunk=stacked["expert_chunk"],
        expert_future=stacked["expert_future"],
        future_horizon=None if stacked["expert_future"] is None else cat["future_horizon"],
    )


def future_label_horizon(n_future: int, n_chunk: int) -> int:
    """H of a store's ``expert_future`` labels of ``n_future`` points beside ``expert_chunk``
    labels of ``n_chunk``: the running command's H points and the anchor come first.

    Raises:
        DatasetError: the two do not fit that layout.
    """
    h = n_future - n_chunk - 1
    if h < 1:
        raise DatasetError(
            f"expert_future has {n_future} points and expert_chunk {n_chunk}: expected "
            "H + 1 more (the command to t+H and the anchor)"
        )
    return h


def _stack_labels(labels: list[np.ndarray | None], T: list[np.ndarray]) -> np.ndarray | None:
    """The stores' (n, L_i, 10) labels as one (N, max L, 10) array (a short plan's last point
    repeated; NaN for the frames of a store without them), or None if no store has them."""
    if all(x is None for x in labels):
        return None
    n_pts = max(x.shape[1] for x in labels if x is not None)
    return np.concatenate(
        [
            np.full((len(t), n_pts, 10), np.nan, np.float32)
            if x is None
            else np.concatenate([x, np.repeat(x[:, -1:], n_pts - x.shape[1], 1)], 1)
            for x, t in zip(labels, T, strict=True)
        ]
    )


def sample_indices(ep: Episodes, v: VariantConfig, chunk_len: int) -> dict[str, np.ndarray]:
    """Frame indices of every sample (one per frame): ``frames`` (N, To), ``proprio`` (N, Tp),
    ``anchor`` (N,), ``actions`` (N, Na), ``future`` (N,)."""
    i = np.arange(len(ep))
    s, e = ep.start, ep.end - 1

    def clip(x: np.ndarray) -> np.ndarray:
        return np.clip(x, s[:, None], e[:, None])

    return {
        "frames": clip(i[:, None] + np.arange(-v.n_obs_frames + 1, 1)),
        "proprio": clip(i[:, None] + np.arange(-v.n_obs_poses + 1, 1)),
        "anchor": np.minimum(i + (v.horizon if v.anchor == "future" else 0), e),
        "actions": clip(i[:, None] + v.action_offset_steps + np.arange(chunk_len)),
        "future": np.minimum(i + v.horizon, e),
    }


def proprio_vector(
    T_anchor: np.ndarray,
    T_obs: np.ndarray,
    width: np.ndarray,
    T_start: np.ndarray,
    *,
    observed: bool = True,
    anchor_width: np.ndarray | float | None = None,
) -> np.ndarray:
    """The proprio vector (…, 10·(Tp + 1)).

    Args:
        T_anchor: (…, 4, 4) the chunk's anchor.
        T_obs: (…, Tp, 4, 4) the observed tcp poses.
        width: (…, Tp) their gripper widths [m].
        T_start: (…, 4, 4) the episode's first tcp pose.
        observed: False holds the observed poses relative to the anchor at the identity
            (``VariantConfig.proprio_observed``).
    """
    width = np.asarray(width)
    rel = rot6d.relative(T_anchor, T_obs)
    if not observed:
        rel = np.broadcast_to(np.eye(4), rel.shape)
    p9 = rot6d.matrix_to_pose9(rel)
    x = np.concatenate([p9, width[..., None]], axis=-1)
    ws = rot6d.matrix_to_pose9(rot6d.relative(T_start, np.asarray(T_anchor)[..., None, :, :]))
    wa = width[..., -1:] if anchor_width is None else np.asarray(anchor_width, float)[..., None]
    x = np.concatenate([x, np.concatenate([ws, wa[..., None]], axis=-1)], axis=-2)
    return x.reshape(*x.shape[:-2], -1)


def action_targets(T_anchor: np.ndarray, T_act: np.ndarray, width_cmd: np.ndarray) -> np.ndarray:
    """(…, 4, 4) anchor, (…, N, 4, 4) poses, (…, N) commanded widths -> (…, N, 10)."""
    p9 = rot6d.matrix_to_pose9(rot6d.relative(T_anchor, T_act))
    return np.concatenate([p9, np.asarray(width_cmd)[..., None]], axis=-1)


def paint_frames(
    ep: Episodes,
    keypoints: np.ndarray,
    flow: np.ndarray,
    valid: np.ndarray,
    style: str,
    paint_fn: object,
    num_keypoints: int | None = None,
) -> np.ndarray:
    """(N, H, W, 3) uint8: every frame j painted with its flow j -> j+H.

    ``num_keypoints`` K paints only the first K of the source's keypoints
    (:func:`policy.diffusion.flow_paint.select_keypoints`, as the runtime does); None all.
    """
    if num_keypoints is not None:  # two_points: K of the source's keypoints
        from policy.diffusion.flow_paint import select_keypoints

        keypoints, flow, valid = select_keypoints(keypoints, flow, valid, num_keypoints)
    return np.stack(
        [
            paint_fn(ep.images[j], keypoints[j], flow[j], style=style, valid=valid[j])
            for j in range(len(ep))
        ]
    )


@torch.no_grad()
def stem_features(
    stem: torch.nn.Module, images: np.ndarray, size: int, batch: int = 256
) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, C, s, s) fp16 features of the frozen stem."""
    out = []
    for a in range(0, len(images), batch):
        out.append(stem(preprocess_images(images[a : a + batch], size)).half())
    return torch.cat(out)


class SampleSet:
    """The samples of one variant with cached stem features, and the episode-grouped batches.

    Args:
        ep: the frames.
        v: the variant.
        arch: the sizes.
        feats: (N, C, s, s) features of the images the variant sees (real or painted).
        real_feats: (N, C, s, s) features of the real frames (the contrastive target).
    """

    def __init__(
        self,
        ep: Episodes,
        v: VariantConfig,
        arch: ArchConfig,
        feats: torch.Tensor,
        real_feats: torch.Tensor,
    ) -> None:
        self.ep, self.v = ep, v
        idx = sample_indices(ep, v, arch.chunk_len)
        self.idx = idx
        n, i = len(ep), np.arange(len(ep))
        off = np.full(n, v.action_offset_steps)  # actions from t + off
        ahead = np.full(n, v.horizon if v.anchor == "future" else 0)  # anchor at t + ahead
        if v.anchor == "future" and v.cold_start_steps:
            # the first inference of a run: no chunk runs yet, so the robot is still where it
            # was when the frame was taken and the runtime's s(t+H) is that pose; from there
            # the chunk does what the demonstration did from t (umi's targets), not from t+H
            cold = ep.step < v.cold_start_steps
            off[cold] = ahead[cold] = 0
        Ta = ep.T[np.minimum(i + ahead, ep.end - 1)]
        Wa = ep.width_cmd[np.minimum(i + ahead, ep.end - 1)]  # the anchor's commanded width
        k = np.clip(
            i[:, None] + off[:, None] + np.arange(arch.chunk_len),
            ep.start[:, None],
            ep.end[:, None] - 1,
        )
        T_act, w_act = ep.T[k], ep.width_cmd[k]
        lab = np.flatnonzero(ep.labelled)
        if lab.size:  # relabelled steps: the expert's plan from the step's measured pose
            T_plan, T_act[lab], w_act[lab] = _plan_points(
                ep.expert_chunk[lab], off[lab], arch.chunk_len
            )
            fut = ahead[lab] > 0  # s(t+H) is the plan's point H (s(t) stays the measured pose)
            last = T_plan.shape[1] - 1
            pick = np.flatnonzero(fut), np.minimum(ahead[lab][fut], last)
            Ta[lab[fut]] = T_plan[pick]
            Wa[lab[fut]] = ep.expert_chunk[lab[fut], pick[1], 9]
        lab = np.flatnonzero(ep.future_labelled(v.horizon) & (ahead == v.horizon))
        if v.anchor == "future" and lab.size:
            # a future-anchored learner's steps: the anchor the runtime gave it (point H) and
            # the expert's plan from there, from t+H (points H+1 …; cold-start steps keep the
            # measured-pose plan)
            T_plan, T_act[lab], w_act[lab] = _plan_points(
                ep.expert_future[lab], off[lab] + 1, arch.chunk_len
            )
            Ta[lab] = T_plan[np.arange(len(lab)), v.horizon]
            Wa[lab] = ep.expert_future[lab, v.horizon, 9]  # the learner's command at t+H
        self.proprio = torch.from_numpy(
            proprio_vector(
                Ta,
                ep.T[idx["proprio"]],
                ep.width[idx["proprio"]],
                ep.T[ep.start],
                observed=v.proprio_observed,
                anchor_width=Wa if v.anchor_width else None,
            )
        ).float()
        self.actions = torch.from_numpy(action_targets(Ta, T_act, w_act)).float()
        self.feats, self.real_feats = feats, real_feats
        self.frames = torch.from_numpy(idx["frames"])
        self.future = torch.from_numpy(idx["future"])
        self.train_ids = np.flatnonzero(~ep.split)
        self.val_ids = np.flatnonzero(ep.split)
        self._by_episode = {
            int(e): np.flatnonzero((ep.episode == e) & ~ep.split)
            for e in np.unique(ep.episode[~ep.split])
        }

    def batch(self, ids: np.ndarray, shift: np.ndarray | None = None) -> dict[str, torch.Tensor]:
        """The batch of samples ``ids`` (B,); ``shift`` (B, 2) integer feature-map shifts."""
        t = torch.from_numpy(np.asarray(ids))
        feats = self.feats[self.frames[t]]
        fut = self.real_feats[self.future[t]]
        if shift is not None:
            feats, fut = _shift(feats, shift), _shift(fut[:, None], shift)[:, 0]
        return {
            "feats": feats,
            "proprio": self.proprio[t],
            "actions": self.actions[t],
            "future_feats": fut,
            "episode": torch.from_numpy(self.ep.episode[ids]),
            "step": torch.from_numpy(self.ep.step[ids]),
        }

    def draw(self, rng: np.random.Generator, batch_size: int, per_episode: int) -> np.ndarray:
        """(B,) training sample ids: ``B / per_episode`` episodes × ``per_episode`` steps."""
        eps = list(self._by_episode)
        n_ep = max(1, batch_size // per_episode)
        chosen = rng.choice(len(eps), size=n_ep, replace=n_ep > len(eps))
        out = []
        for c in chosen:
            pool = self._by_episode[eps[c]]
            out.append(rng.choice(pool, size=per_episode, replace=per_episode > len(pool)))
        return np.concatenate(out)[:batch_size]


def _plan_points(
    plan: np.ndarray, first: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels (M, L, 10) -> their poses (M, L, 4, 4), and the poses (M, n, 4, 4) and widths
    (M, n) of points ``first`` … ``first + n - 1`` of each (M,), the last point held."""
    plan = plan.astype(np.float64)
    T_plan = rot6d.pose9_to_matrix(plan[..., :9])
    rows = np.arange(len(plan))[:, None]
    j = np.minimum(first[:, None] + np.arange(n), plan.shape[1] - 1)
    return T_plan, T_plan[rows, j], plan[rows, j, 9]


def _shift(f: torch.Tensor, shift: np.ndarray) -> torch.Tensor:
    """(B, T, C, s, s) features moved by (B, 2) integer cells, edges replicated."""
    if not np.any(shift):
        return f
    m = int(np.abs(shift).max())
    b, t, c, h, w = f.shape
    p = torch.nn.functional.pad(f.reshape(b, t * c, h, w).float(), (m, m, m, m), mode="replicate")
    out = torch.stack(
        [p[i, :, m + dy : m + dy + h, m + dx : m + dx + w] for i, (dx, dy) in enumerate(shift)]
    )
    return out.reshape(b, t, c, h, w).to(f.dtype)


__all__ = [
    "DataConfig",
    "DatasetError",
    "Episodes",
    "GRIPPER_TARGET_KEY",
    "SampleSet",
    "StoreReader",
    "action_targets",
    "future_label_horizon",
    "load_episodes",
    "paint_frames",
    "proprio_vector",
    "sample_indices",
    "stem_features",
]
