"""Demonstration data: a zarr replay buffer in UMI's layout, and the episode recorder."""

from legs_f2f.data.replay_buffer import EPISODE_ENDS, ReplayBuffer, ReplayBufferError

__all__ = ["EPISODE_ENDS", "ReplayBuffer", "ReplayBufferError"]
