"""Asynchronous execution runtime: latency model, delayed observations, timestamped action
queue, the paper's inference modes behind one policy interface, and the runner."""

from __future__ import annotations

from legs_f2f.runtime.action_queue import AGGREGATIONS, ActionQueue, ActionQueueError, stamp
from legs_f2f.runtime.future_providers import ConstantVelocityProvider
from legs_f2f.runtime.latency import (
    PAPER_LATENCY,
    Delay,
    LatencyError,
    LatencyModel,
    LatencySample,
    horizon_steps,
    parse_latency,
)
from legs_f2f.runtime.modes import MODES, Mode, ModeConfig, ModeError
from legs_f2f.runtime.obs_buffer import (
    Observation,
    ObservationBuffer,
    ObservationError,
    ObservationWindow,
)
from legs_f2f.runtime.policy_interface import (
    ActionChunk,
    FutureObservation,
    FutureObservationProvider,
    Guidance,
    Policy,
    PolicyInput,
    store_observation,
)
from legs_f2f.runtime.rtc import apply_guidance, soft_prefix_weights

__all__ = [
    "AGGREGATIONS",
    "MODES",
    "PAPER_LATENCY",
    "ActionChunk",
    "ActionQueue",
    "ActionQueueError",
    "ConstantVelocityProvider",
    "Delay",
    "Observation",
    "FutureObservation",
    "FutureObservationProvider",
    "Guidance",
    "LatencyError",
    "LatencyModel",
    "LatencySample",
    "Mode",
    "ModeConfig",
    "ModeError",
    "ObservationBuffer",
    "ObservationError",
    "ObservationWindow",
    "Policy",
    "PolicyInput",
    "apply_guidance",
    "horizon_steps",
    "parse_latency",
    "soft_prefix_weights",
    "stamp",
    "store_observation",
]
