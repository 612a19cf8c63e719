"""The replay buffer, re-exported: it lives in :mod:`policy.data.replay_buffer` so that
training reads stores with ``policy`` installed alone."""

from policy.data.replay_buffer import (
    EPISODE_ENDS,
    ReplayBuffer,
    ReplayBufferError,
    register_image_codecs,
)

__all__ = ["EPISODE_ENDS", "ReplayBuffer", "ReplayBufferError", "register_image_codecs"]
