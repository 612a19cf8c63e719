"""Open loop through the runtime adapter: recorded windows of held-out demonstrations in, the
chunk's error against the recorded motion out; prints the mean error per mode.

    python benchmarks/diffusion_adapter_open_loop.py --bundle checkpoints/policy/carrot_handover \\
        --data /work/data/v1/carrot_handover.zarr --episodes 185-195 --modes sync,f2f

Unlike ``diffusion_open_loop.py`` (cached stem features, the training path), each sample goes
through :class:`~legs_f2f.runtime.learned_policy.LearnedPolicy` exactly as a run calls it: a
6-frame window of recorded 96² frames (Flow2Future and painting for ``f2f``), the anchor the
mode expects taken from the recording (s(t) or the recorded pose at t+H), and the chunk in
odom. The error is the mean distance of the first 8 positions (what ``sync`` executes) to the
recorded ones; every 4th step of each episode from its 6th on.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    import torch

    from legs_f2f.runtime.learned_policy import load_bundle
    from legs_f2f.runtime.obs_buffer import ObservationWindow
    from legs_f2f.runtime.policy_interface import PolicyInput
    from policy import rot6d
    from policy.diffusion.dataset import StoreReader

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", required=True)
    ap.add_argument("--data", required=True, help="a demonstration store")
    ap.add_argument("--episodes", default="185-195", help="A-B: episodes A..B-1 (held out)")
    ap.add_argument("--modes", default="sync,f2f")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    lo, hi = (int(x) for x in a.episodes.split("-"))
    r = StoreReader(a.data)
    ends = r.episode_ends
    if not 1 <= lo < hi <= len(ends):
        print(f"error: --episodes {a.episodes} outside 1..{len(ends)}", file=sys.stderr)
        return 2
    img = r.get("camera0_rgb")
    T = rot6d.pose_to_matrix(r.get("robot0_eef_pos"), r.get("robot0_eef_rot_axis_angle"))
    w = r.get("robot0_gripper_width")[:, 0]
    bundle = load_bundle(a.bundle)
    for mode in a.modes.split(","):
        pol = bundle.policy_for_mode(mode)
        h = pol.variant.action_offset_steps
        errs = []
        for e in range(lo, hi):
            s, end = int(ends[e - 1]), int(ends[e])
            pol.reset(e)
            for t in range(s + 6, end - 8 - h, 4):
                idx = np.arange(t - 5, t + 1)
                win = ObservationWindow.from_arrays(
                    0.1 * (t - s), 0.1 * (idx - s), T[idx], w[idx], img[idx]
                )
                inp = PolicyInput(
                    mode=mode,
                    obs=win,
                    dt=0.1,
                    horizon=h,
                    chunk_len=16,
                    t_anchor=0.1 * (t - s + h),
                    anchor_T_odom_tcp=T[t + h],
                    anchor_gripper_width=float(w[t + h]),
                )
                p = pol(inp).T_odom_tcp[:8, :3, 3]
                errs.append(float(np.linalg.norm(p - T[t + h : t + h + 8, :3, 3], axis=1).mean()))
        print(
            f"{mode} ({pol.variant.name}): mean error of the first 8 positions "
            f"{np.mean(errs) * 100:.1f} cm over {len(errs)} windows of episodes {lo}..{hi - 1}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
