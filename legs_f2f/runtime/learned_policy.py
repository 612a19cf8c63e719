"""The learned diffusion policy behind the runtime's :class:`Policy` interface, and bundles.

A bundle is a directory with one checkpoint per variant (``BUNDLE/<variant>/model.safetensors
+ config.json``, see :mod:`policy.diffusion.checkpoint`). Each mode uses its variant::

    sync, naive_async, rtc -> umi     mf_umi -> mf_umi     vlash -> vlash
    f2f -> f2f_ap (ô from the Flow2Future module it was trained with)
    oracle -> f2f_ap fed the ground-truth flow painted the same way (the upper bound)

The oracle's flow is the dataset's label: the runtime's true future carries the target's mask
in every frame of the episode up to t+H (``FutureObservation.object_masks``); the adapter
tracks them with the labeller the demonstrations were labelled with
(:class:`policy.flow_labels.KeypointTracker`, the per-frame half of ``label_episode``, default
settings, as :mod:`legs_f2f.data.recorder` runs it), frame by frame as they come, and paints
each window frame j with its label j -> j+H (H the checkpoint's) with the checkpoint's
painter and style. It needs no Flow2Future checkpoint. A variant that paints K keypoints of
its source's (``two_points``) paints the first K (:func:`policy.diffusion.flow_paint.
select_keypoints`), in ``f2f`` and ``oracle`` alike, as it was trained.

One inference (the processor, LeRobot's split: the model maps tensors to tensors)::

    PolicyInput ─▶ last To frames (painted with each frame's flow for f2f / oracle)
                ─▶ stem ─▶ feats (1, To, C, s, s)
                ─▶ proprio: the Tp newest tcp poses relative to the anchor + widths, and the
                   anchor relative to the episode's first pose (kept from the first call
                   after ``reset``)
                ─▶ DDIM (16 steps; rtc: guided by the running chunk) ─▶ (N, 10) relative
                ─▶ T_odom_tcp = T_odom_anchor @ T_anchor_k, width clipped to [0, max]

Every call draws its initial DDIM noise from (episode seed, call index) (``noise="call"``,
the default), so a run is reproducible and each call samples the action distribution afresh.
``noise="episode"`` starts every call of an episode from the same noise instead: the sampler
is then a deterministic function of the observation, and consecutive chunks from similar
observations agree, but a decision between modes (close the fingers or not) is the same at
every call from a still state, so a learner hovering at the grasp point with noise that
falls on "open" never closes (carrot handover, e1 checkpoints, 20 seeds: vlash 2/20 with
the episode's noise, 4/20 with the call's).

A future-anchored variant confirms a release (``release_confirm`` k, by default
:data:`RELEASE_CONFIRM` = 2; k = 1 follows every chunk as sampled): while the running
command holds the fingers shut at t+H (``inp.anchor_gripper_width`` <=
:data:`RELEASE_CLOSED`) and the newest measured width says they stopped on an object (in
(:data:`RELEASE_EMPTY`, :data:`RELEASE_HELD`]: not shut on nothing, not still open), a chunk
that opens them (median width > :data:`RELEASE_OPEN`) is followed only when it is the k-th
such call in a row; until then its widths are held at the anchor's (any width over it, such
as a one-action spike at the chunk's start, too). A sampled "open" is then a vote, not a
command: on the carrot handover (shipped e2 bundle, seeds 10000-10049) a call with the carrot
held and the anchor shut samples an opening chunk in 19 % (f2f) / 10 % (vlash) of calls, and
at five calls a second the hold of 1 s after the release rarely survived that; with k = 2,
the same seeds: f2f 8/50 -> 14/50, vlash 15/50 -> 16/50. It costs a real release (k - 1)
calls (0.2 s each at the paper's latency); the variants anchored on s(t) get no running
command and are not touched.

The anchor is the mode's (``inp.anchor_T_odom_tcp``: s(t) or s(t+H)) for the variants
trained on it; a variant trained with the s(t) anchor (``no_future_state``) takes the newest
frame's pose. The adapter reads only the images and the robot state of the window, never the
privileged object poses or masks, except in ``oracle``, whose ground truth (the target's
masks up to t+H) is its point.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from legs_f2f.runtime.policy_interface import ActionChunk, PolicyInput
from policy import rot6d
from policy.diffusion import flow_paint
from policy.diffusion.checkpoint import CheckpointError, load_policy, read_config
from policy.diffusion.dataset import proprio_vector
from policy.diffusion.encoder import preprocess_images
from policy.diffusion.normalizer import GRIPPER_MAX
from policy.flow_labels import FlowLabelConfig, KeypointTracker

MODE_VARIANTS = {
    "sync": "umi",
    "naive_async": "umi",
    "rtc": "umi",
    "mf_umi": "mf_umi",
    "vlash": "vlash",
    "f2f": "f2f_ap",
    "oracle": "f2f_ap",
}
"""The variant each inference mode runs."""
NOISE_MODES = ("call", "episode")
"""Where a call's initial DDIM noise comes from (see the module docstring)."""
CANDIDATES = 4
"""Chunks sampled per call, one of them kept by the selection (see :class:`LearnedPolicy`)."""
SELECTIONS = ("consistent", "medoid", "both")
"""How one of a call's candidate chunks is kept (see :meth:`LearnedPolicy._select`)."""
SELECTION = "medoid"
"""The default of :data:`SELECTIONS`."""
RELEASE_CONFIRM = 2
"""Calls in a row that must ask to open a held close (see the module docstring)."""
RELEASE_CLOSED = 0.01
"""[m] an anchor width at or under this: the running command holds the fingers shut."""
RELEASE_EMPTY = 0.01
"""[m] a newest measured width at or under this: the fingers closed on nothing (no release
confirmation: a close that missed may reopen at once)."""
RELEASE_HELD = 0.06
"""[m] a newest measured width over this: the fingers have not been seen to stop on an
object yet (no release confirmation either)."""
RELEASE_OPEN = 0.04
"""[m] a chunk whose median width is over this asks to open the fingers."""


class BundleError(ValueError):
    """A bundle directory that is missing, lacks a variant, or cannot serve a mode."""


class LearnedPolicyError(ValueError):
    """A policy input the checkpoint was not trained for (frames, latency, anchor)."""


class LearnedPolicy:
    """One checkpoint as a runtime :class:`~legs_f2f.runtime.policy_interface.Policy`.

    Args:
        ckpt: the variant's checkpoint directory.
        mode: the inference mode it serves (decides where ô's flow comes from).
        flow_source: for painted variants in ``f2f``, a callable ``(frames (B, 6, H, W, 3)
            uint8) -> (keypoints (B, K, 2), flow (B, K, 2), valid (B, K))`` [px]; None for
            the real-image variants and for ``oracle`` (which labels the true flow from
            ``inp.future.object_masks``).
        noise: where each call's initial DDIM noise comes from, one of
            :data:`NOISE_MODES` (see the module docstring).
        release_confirm: future-anchored variants: the calls in a row that must ask to
            open fingers the running command holds shut before a chunk opens them (1: every
            chunk is followed as sampled; see the module docstring).
        candidates: chunks sampled per call (one batch), of which ``selection`` keeps one
            (1: the one sample, bit for bit the single-sample path). A multimodal policy
            sampled once per call picks a mode per call (in or out of the grasp, ahead of or
            behind the carrot) and the tcp swings between them through the grasp point.
        selection: which candidate is kept, one of :data:`SELECTIONS` (see
            :meth:`_select`). Carrot handover, shipped e3 `f2f_ap`, seeds 10000-10149, K = 4:
            ``consistent`` 84/150, ``medoid`` 98/150, ``both`` 91/150 (one sample: 52/150);
            ``consistent`` with K = 8 kept to a hover (9/50).

    Raises:
        BundleError: a checkpoint that cannot be loaded, a painted variant in ``f2f``
            without a flow source, a flow source in ``oracle``, an unknown painter, a
            K < 4 variant whose checkpoint did not paint the first K keypoints, or a
            ``release_confirm`` or ``candidates`` that is not an int >= 1, an unknown
            ``selection``.
    """

    def __init__(
        self,
        ckpt: Path,
        mode: str,
        flow_source: object | None = None,
        noise: str = "call",
        release_confirm: int = RELEASE_CONFIRM,
        candidates: int = CANDIDATES,
        selection: str = SELECTION,
    ) -> None:
        if noise not in NOISE_MODES:
            raise BundleError(f"noise must be one of {NOISE_MODES}, got {noise!r}")
        if selection not in SELECTIONS:
            raise BundleError(f"selection must be one of {SELECTIONS}, got {selection!r}")
        self.selection = selection
        for name, n in (("release_confirm", release_confirm), ("candidates", candidates)):
            if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
                raise BundleError(f"{name} must be an int >= 1, got {n!r}")
        self.noise = noise
        self.candidates = int(candidates)
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (times, positions) last chunk
        self.release_confirm = int(release_confirm)
        self._open_asks = 0  # calls in a row that asked to open a held close
        self._calls = 0
        try:
            self.model, self.config = load_policy(Path(ckpt))
        except CheckpointError as e:
            raise BundleError(str(e)) from None
        self.mode = mode
        self.variant = self.model.variant
        self.flow_source = flow_source
        self._seed = 0
        self._flow_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._T_start: np.ndarray | None = None
        self._tracker: KeypointTracker | None = None  # oracle: the labeller, frame by frame
        self._tracked_t: list[float] = []  # oracle: capture times the tracker has seen
        oracle = mode == "oracle"
        if self.variant.uses_flow and not oracle and flow_source is None:
            raise BundleError(
                f"variant {self.variant.name!r} in mode {mode!r} needs a Flow2Future predictor"
            )
        if oracle and flow_source is not None:
            raise BundleError("mode 'oracle' paints the ground-truth flow; give no flow_source")
        self.n_frames_f2f = 6
        self._paint = None
        if self.variant.uses_flow:
            flow = self.config.get("flow") or {}
            name = flow.get("painter", flow_paint.PAINTER)
            try:
                self._paint = flow_paint.painter(name)
            except (ValueError, ImportError) as e:
                raise BundleError(f"{ckpt}: painter {name!r} is not available: {e}") from None
            k = self.variant.num_keypoints
            if k != 4 and (
                flow.get("num_keypoints") != k
                or flow.get("keypoint_selection") != flow_paint.KEYPOINT_SELECTION
            ):
                raise BundleError(
                    f"{ckpt}: variant {self.variant.name!r} paints K = {k} keypoints, but the "
                    f"checkpoint was trained painting {flow.get('num_keypoints')} (selection "
                    f"{flow.get('keypoint_selection')!r}, the runtime paints the "
                    f"{flow_paint.KEYPOINT_SELECTION!r} {k}); retrain it: "
                    f"{self.config.get('command', '?')}"
                )

    def reset(self, seed: int) -> None:
        self._seed = int(seed)
        self._calls = 0
        self._open_asks = 0
        self._prev = None
        self._flow_cache.clear()
        self._T_start = None
        self._tracker = None
        self._tracked_t = []

    # --- the processor --------------------------------------------------------------------

    def _flows(self, inp: PolicyInput, idx: list[int]) -> list[tuple[np.ndarray, ...]]:
        """(keypoints, flow, valid) of window frames ``idx``, each predicted from the 6 frames
        ending at it (the window's oldest repeated where it is short); a frame's prediction is
        reused by later calls."""
        w = inp.obs
        out = []
        for j in idx:
            t = float(w.timestamps[j])
            if t not in self._flow_cache:
                sel = np.clip(np.arange(j - self.n_frames_f2f + 1, j + 1), 0, None)
                kp, fl, va = self.flow_source(w.images[sel][None])
                self._flow_cache[t] = (kp[0], fl[0], va[0])
            out.append(self._flow_cache[t])
        if len(self._flow_cache) > 64:
            for t in sorted(self._flow_cache)[:-16]:
                del self._flow_cache[t]
        return out

    def _track(self, inp: PolicyInput) -> None:
        """Oracle: feed the labeller the frames of ``inp.future``'s mask history that it has
        not seen yet (the history starts at the episode's first frame and only grows)."""
        f = inp.future
        if f is None or f.object_masks is None:
            raise LearnedPolicyError(
                "mode 'oracle' labels the true flow from the target's masks, and the input's "
                "true future carries none (run the runtime with render=True)"
            )
        ts, masks = f.mask_timestamps, f.object_masks
        n = len(self._tracked_t)
        if len(ts) < n or not np.allclose(ts[:n], self._tracked_t, rtol=0.0, atol=1e-6):
            raise LearnedPolicyError(
                "the oracle's mask history does not continue the frames already labelled "
                "(call reset(seed) at the start of every episode)"
            )
        if self._tracker is None:
            self._tracker = KeypointTracker(masks.shape[1:], config=FlowLabelConfig())
        for t, m in zip(ts[n:], masks[n:], strict=True):
            self._tracker.update(m)
            self._tracked_t.append(float(t))

    def oracle_flows(self, inp: PolicyInput) -> list[tuple[np.ndarray, ...]]:
        """Oracle: the ground-truth (keypoints (4, 2), flow (4, 2), valid (4,)) [px] of each
        window frame j, its dataset label j -> j+H from the masks up to ``inp.future.t``
        (before the variant's K is selected).

        Raises:
            LearnedPolicyError: no masks, a history that does not continue, or a frame
                j+H that is not in it (the camera is not at the action rate δt).
        """
        self._track(inp)
        h = self.variant.horizon
        lab = self._tracker.labels(h)
        t_hist = np.array(self._tracked_t)
        out = []
        for t in inp.obs.timestamps:
            i = int(np.argmin(np.abs(t_hist - t)))
            if abs(t_hist[i] - t) > 1e-6:
                raise LearnedPolicyError(f"frame t = {t:.4f} s is not in the oracle's masks")
            if i + h >= len(t_hist) or abs(t_hist[i + h] - (t + h * inp.dt)) > 1e-6:
                raise LearnedPolicyError(
                    f"the oracle labels frame t = {t:.4f} s to t + H·δt = {t + h * inp.dt:.4f} s "
                    f"(H = {h} frames), which its masks (up to {t_hist[-1]:.4f} s, "
                    f"{len(t_hist)} frames) do not hold at H frames later"
                )
            out.append((lab.keypoints[i], lab.flow[i], lab.valid[i]))
        return out

    def _frames(self, inp: PolicyInput) -> np.ndarray:
        w, v = inp.obs, self.variant
        if w.images is None:
            raise LearnedPolicyError(
                "the learned policy needs images (run the runtime with render=True)"
            )
        n = len(w)
        if n < v.n_obs_frames:
            raise LearnedPolicyError(f"variant {v.name!r} wants {v.n_obs_frames} frames, got {n}")
        idx = list(range(n - v.n_obs_frames, n))
        frames = w.images[idx]
        if not v.uses_flow:
            return frames
        if self.mode == "oracle":
            m = inp.future.object_masks if inp.future is not None else None
            if m is not None and m.shape[1:] != frames.shape[1:3]:
                raise LearnedPolicyError(
                    f"the oracle's masks are {m.shape[1:]}, its frames {frames.shape[1:3]}"
                )
            labelled = self.oracle_flows(inp)
            flows = [labelled[j] for j in idx]
        else:
            flows = self._flows(inp, idx)
        out = []
        for f, (kp, fl, va) in zip(frames, flows, strict=True):
            kp, fl, va = flow_paint.select_keypoints(kp, fl, va, v.num_keypoints)
            out.append(self._paint(f, kp, fl, style=v.paint_style, valid=va))
        return np.stack(out)

    def _noise_seed(self) -> int:
        """The seed of this call's initial DDIM noise (see the module docstring)."""
        if self.noise == "episode":
            return self._seed
        self._calls += 1
        return int(np.random.SeedSequence([self._seed, self._calls]).generate_state(1)[0])

    def _confirm_release(self, inp: PolicyInput, width: np.ndarray) -> np.ndarray:
        """The chunk's widths with a release of a held close confirmed (see the module
        docstring): held at the anchor's until ``release_confirm`` calls in a row ask."""
        if self.release_confirm <= 1 or self.variant.anchor != "future":
            return width
        a = float(inp.anchor_gripper_width)
        seen = float(inp.obs.gripper_width[-1])
        if a > RELEASE_CLOSED or not RELEASE_EMPTY < seen <= RELEASE_HELD:
            self._open_asks = 0
            return width
        if float(np.median(width)) > RELEASE_OPEN:
            self._open_asks += 1
            if self._open_asks >= self.release_confirm:
                self._open_asks = 0
                return width
        else:
            self._open_asks = 0
        return np.minimum(width, max(a, 0.0))

    def _select(self, times: np.ndarray, Ts: list[np.ndarray]) -> int:
        """Index of the candidate chunk to follow (``selection``): ``consistent``, the one
        whose positions keep closest to the previous chunk's over the times both cover;
        ``medoid``, the one closest on average to the other candidates (the majority's
        mode); ``both``, the sum of the two mean distances [m]."""
        k = len(Ts)
        cost = np.zeros(k)
        if self.selection in ("consistent", "both") and self._prev is not None:
            t_prev, p_prev = self._prev
            over = (times >= t_prev[0] - 1e-9) & (times <= t_prev[-1] + 1e-9)  # times both cover
            if over.any():
                ref = np.stack([np.interp(times[over], t_prev, p_prev[:, j]) for j in range(3)], 1)
                cost += [float(np.linalg.norm(T[over, :3, 3] - ref, axis=1).mean()) for T in Ts]
        if self.selection in ("medoid", "both"):
            p = np.stack([T[:, :3, 3] for T in Ts])  # (k, N, 3)
            d = np.linalg.norm(p[:, None] - p[None], axis=-1).mean(-1)  # (k, k)
            cost += d.sum(1) / (k - 1)
        return int(np.argmin(cost))

    def __call__(self, inp: PolicyInput) -> ActionChunk:
        v, a = self.variant, self.model.arch
        offset = round((inp.t_anchor - inp.obs.t) / inp.dt)
        if offset != v.action_offset_steps:
            raise LearnedPolicyError(
                f"variant {v.name!r} predicts actions from t+{v.action_offset_steps} steps; "
                f"mode {inp.mode!r} asks from t+{offset} (latency H = {inp.horizon})"
            )
        if inp.chunk_len > a.chunk_len:
            raise LearnedPolicyError(f"chunk_len {inp.chunk_len} > the model's {a.chunk_len}")
        w = inp.obs
        T_anchor = np.asarray(inp.anchor_T_odom_tcp) if v.anchor == "future" else w.T_odom_tcp[-1]
        tp = v.n_obs_poses
        sel = np.arange(len(w) - tp, len(w)).clip(0)
        if self._T_start is None:  # the episode's first pose: the oldest frame of the first call
            self._T_start = np.array(w.T_odom_tcp[0])
        proprio = proprio_vector(
            T_anchor,
            w.T_odom_tcp[sel],
            w.gripper_width[sel],
            self._T_start,
            observed=v.proprio_observed,
            anchor_width=inp.anchor_gripper_width if v.anchor_width else None,
        )
        with torch.no_grad():
            x = preprocess_images(self._frames(inp), a.image_size)
            feats = self.model.stem(x)[None]
        guide = weights = None
        if inp.guidance is not None:
            n = min(len(inp.guidance.weights), a.chunk_len)
            rel = rot6d.relative(T_anchor, np.asarray(inp.guidance.T_odom_tcp)[:n])
            g = np.zeros((a.chunk_len, 10))
            g[:n, :9] = rot6d.matrix_to_pose9(rel)
            g[:n, 9] = inp.guidance.gripper_width[:n]
            wts = np.zeros(a.chunk_len)
            wts[:n] = inp.guidance.weights[:n]
            guide = torch.from_numpy(g).float()[None]
            weights = torch.from_numpy(wts).float()[None]
        k = self.candidates
        pro = torch.from_numpy(proprio).float()[None]
        if k > 1:  # (k = 1 keeps the tensors as they are: bit for bit the one-sample path)
            feats = feats.repeat(k, *([1] * (feats.dim() - 1)))
            pro = pro.repeat(k, 1)
            guide = None if guide is None else guide.repeat(k, 1, 1)
            weights = None if weights is None else weights.repeat(k, 1)
        rel = (
            self.model.sample(
                feats, pro, torch.Generator().manual_seed(self._noise_seed()), guide, weights
            )
            .double()
            .numpy()[:, : inp.chunk_len]
        )
        times = inp.t_anchor + inp.dt * np.arange(inp.chunk_len)
        Ts = [rot6d.absolute(T_anchor, rot6d.pose9_to_matrix(r[:, :9])) for r in rel]
        best = self._select(times, Ts) if k > 1 else 0
        T, rel = Ts[best], rel[best]
        self._prev = (times, T[:, :3, 3].copy())
        width = self._confirm_release(inp, np.clip(rel[:, 9], 0.0, GRIPPER_MAX))
        return ActionChunk(T_odom_tcp=T, gripper_width=width)


@dataclass(kw_only=True)
class Bundle:
    """The checkpoints of one scene, by variant.

    Attributes:
        path: the bundle directory.
        variants: variant name -> checkpoint directory.
    """

    path: Path
    variants: dict[str, Path] = field(default_factory=dict)

    def policy_for_mode(
        self,
        mode: str,
        noise: str = "call",
        release_confirm: int = RELEASE_CONFIRM,
        candidates: int = CANDIDATES,
        selection: str = SELECTION,
    ) -> LearnedPolicy:
        """The policy that serves ``mode`` (see :data:`MODE_VARIANTS`), drawing its DDIM
        noise per ``noise`` (``call`` or ``episode``), confirming releases over
        ``release_confirm`` calls and keeping one of ``candidates`` chunks by ``selection``
        (see :class:`LearnedPolicy`).

        Raises:
            BundleError: an unknown mode, or the bundle lacks the mode's variant.
        """
        if mode not in MODE_VARIANTS:
            raise BundleError(f"unknown mode {mode!r}; valid: {', '.join(MODE_VARIANTS)}")
        name = MODE_VARIANTS[mode]
        if name not in self.variants:
            raise BundleError(
                f"bundle {self.path} has no {name!r} checkpoint (needed by mode {mode!r}); "
                f"it has: {', '.join(sorted(self.variants)) or 'none'}"
            )
        d = self.variants[name]
        flow_source = None
        if mode == "f2f" and read_config(d)["variant"]["image"] == "painted":
            flow_source = _flow2future_source(d)
        return LearnedPolicy(d, mode, flow_source, noise, release_confirm, candidates, selection)


def flow2future_dir(ckpt: Path) -> Path:
    """The Flow2Future checkpoint directory a painted checkpoint was trained with, checked.

    Raises:
        BundleError: the checkpoint was trained on ground-truth flow labels, or its
            Flow2Future checkpoint is missing or is not the one it was trained with (digest).
    """
    flow = read_config(ckpt).get("flow") or {}
    if flow.get("source") != "flow2future":
        raise BundleError(
            f"{ckpt} was trained on ground-truth flow labels; mode 'f2f' needs a checkpoint "
            "trained with --flow2future DIR"
        )
    from policy.diffusion.train import dir_digest

    d = Path(flow["flow2future"])
    if not d.is_absolute():  # relative to the repository root (where checkpoints/ lives)
        d = Path(__file__).resolve().parents[2] / d
    if not d.exists():
        raise BundleError(f"{ckpt} needs the Flow2Future checkpoint {d}, which is missing")
    if dir_digest(d) != flow.get("flow2future_sha256"):
        raise BundleError(
            f"Flow2Future checkpoint {d} is not the one {ckpt} was trained with; retrain it: "
            f"{read_config(ckpt).get('command', '?')}"
        )
    return d


def _flow2future_source(ckpt: Path) -> object:
    """The Flow2Future predictor a painted checkpoint was trained with, as a flow callable."""
    from policy.flow2future.checkpoint import load_flow2future

    d = flow2future_dir(ckpt)
    pred = load_flow2future(d)

    def source(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        out = pred.predict(frames)
        return np.asarray(out.keypoints), np.asarray(out.flow), np.asarray(out.valid)

    return source


def load_bundle(path: str | Path) -> Bundle:
    """The bundle at ``path``: every subdirectory holding a policy checkpoint.

    Raises:
        BundleError: ``path`` is not a directory or holds no checkpoint.
    """
    p = Path(path)
    if not p.is_dir():
        raise BundleError(f"policy bundle {p} is not a directory")
    variants: dict[str, Path] = {}
    for d in sorted(p.iterdir()):
        if (d / "config.json").exists() and (d / "model.safetensors").exists():
            try:
                name = read_config(d)["variant"]["name"]
            except (CheckpointError, KeyError) as e:
                raise BundleError(f"{d}: {e}") from None
            variants[name] = d
    if not variants:
        raise BundleError(f"policy bundle {p} holds no checkpoint (DIR/<variant>/config.json)")
    return Bundle(path=p, variants=variants)


__all__ = [
    "CANDIDATES",
    "MODE_VARIANTS",
    "NOISE_MODES",
    "RELEASE_CONFIRM",
    "RELEASE_CLOSED",
    "RELEASE_EMPTY",
    "RELEASE_HELD",
    "RELEASE_OPEN",
    "Bundle",
    "BundleError",
    "LearnedPolicy",
    "LearnedPolicyError",
    "flow2future_dir",
    "load_bundle",
]
