"""The simulated human hand of the handover scenes.

A kinematic (mocap) hand holds the object through a weld equality — a physical constraint
the solver enforces against gravity and the robot's fingers, not a pose overwrite. The human
is blind: it follows a path drawn at reset, whatever the robot does::

    wait t_delay ─ approach (quadratic Bézier, minimum-jerk timing, mean speed v) ─ hold still
      └ both finger pads press on the object, held between the fingers, for confirm_s
                                                           ─> let go (weld off), retract
      └ patience_s passes without that                     ─> retract with the object

The hand's geoms do not collide, so it never shoves the gripper; it is seen by the cameras.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.scenes.base import SceneConfigError, check_range
from wbc.se3 import mat_to_quat

HAND_BODY = "human_hand"
HAND_WELD = "human_grip"
SKIN = (0.92, 0.76, 0.62, 1.0)


class HandPhase(enum.Enum):
    WAIT = "wait"  # before it starts moving
    APPROACH = "approach"
    OFFER = "offer"  # still at the handover point, holding the object out
    RELEASED = "released"  # let go, retracting empty-handed
    WITHDRAW = "withdraw"  # gave up, retracting with the object


@dataclass(frozen=True, kw_only=True)
class HandConfig:
    """The human's behaviour ranges (each episode draws uniformly inside them).

    Attributes:
        delay_s: wait before moving [s].
        speed: mean approach speed along the path [m/s].
        curve: largest sideways / vertical bow of the path, as a distance [m].
        patience_s: how long it holds the object out before taking it back [s].
        confirm_s: how long both fingers must press before it lets go [s].
        retract_speed: speed of the retreat [m/s].
    """

    delay_s: tuple[float, float] = (0.0, 0.5)
    speed: tuple[float, float] = (0.2, 0.45)
    curve: float = 0.12
    patience_s: tuple[float, float] = (3.0, 5.0)
    confirm_s: float = 0.15
    retract_speed: float = 0.3

    def __post_init__(self) -> None:
        check_range("delay_s", self.delay_s, 0.0, 10.0)
        check_range("speed", self.speed, 0.01, 2.0)
        check_range("patience_s", self.patience_s, 0.1, 60.0)
        if not 0.0 <= self.curve <= 0.5:
            raise SceneConfigError(f"curve must be in [0, 0.5] m, got {self.curve}")
        if not 0.0 < self.confirm_s <= 2.0:
            raise SceneConfigError(f"confirm_s must be in (0, 2] s, got {self.confirm_s}")
        if not 0.01 <= self.retract_speed <= 2.0:
            raise SceneConfigError(
                f"retract_speed must be in [0.01, 2] m/s, got {self.retract_speed}"
            )


def _min_jerk(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


class HumanHand:
    """A blind human hand carrying one object.

    Args:
        config: behaviour ranges.
    """

    def __init__(self, config: HandConfig) -> None:
        self.config = config
        self.phase = HandPhase.WAIT
        self.t_release: float | None = None
        self._hold_since: float | None = None

    # --- model -------------------------------------------------------------------------------

    @staticmethod
    def add_to_spec(
        spec: mujoco.MjSpec,
        object_name: str,
        T_hand_obj: np.ndarray,
        torquescale: float = 1.0,
    ) -> None:
        """Add the hand (a mocap body with a palm and four fingers, non-colliding) and the
        weld that holds ``object_name`` at ``T_hand_obj`` (4, 4) in the hand frame.

        Hand frame: x = the palm's normal (towards the object), z = along the fingers.

        Args:
            spec: the scene's spec.
            object_name: the held body.
            T_hand_obj: (4, 4) the object in the hand frame.
            torquescale: the weld's weight of its rotation error against its position error
                (MuJoCo's ``torquescale``, notionally a length [m]); how firmly the grip
                holds the object's orientation.
        """
        if not 0.0 < torquescale <= 1000.0:
            raise SceneConfigError(f"torquescale must be in (0, 1000], got {torquescale}")
        hand = spec.worldbody.add_body(name=HAND_BODY, mocap=True)
        box = mujoco.mjtGeom.mjGEOM_BOX
        parts = [((0.012, 0.04, 0.045), (0.0, 0.0, 0.0))]  # palm
        parts += [((0.008, 0.008, 0.03), (0.014, y, 0.06)) for y in (-0.027, -0.009, 0.009, 0.027)]
        parts += [((0.008, 0.008, 0.025), (0.02, -0.045, 0.0))]  # thumb
        parts += [((0.03, 0.03, 0.12), (-0.01, 0.0, -0.16))]  # forearm
        for k, (size, pos) in enumerate(parts):
            hand.add_geom(
                name=f"{HAND_BODY}_{k}",
                type=box,
                size=list(size),
                pos=list(pos),
                rgba=list(SKIN),
                contype=0,
                conaffinity=0,
                mass=0.1,
            )
        q = mat_to_quat(T_hand_obj[:3, :3])
        spec.add_equality(
            type=mujoco.mjtEq.mjEQ_WELD,
            name=HAND_WELD,
            name1=HAND_BODY,
            name2=object_name,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            solref=[0.02, 1.0],
            data=[0, 0, 0, *T_hand_obj[:3, 3], *q, torquescale, 0.0],
        )

    def bind(self, model: mujoco.MjModel) -> None:
        """Find the hand's mocap index and weld id in the compiled model."""
        self._mocap = int(model.body(HAND_BODY).mocapid[0])
        self._eq = int(model.equality(HAND_WELD).id)

    # --- episode -----------------------------------------------------------------------------

    def plan(
        self,
        rng: np.random.Generator,
        p_start: np.ndarray,
        p_goal: np.ndarray,
        R_world_hand: np.ndarray,
    ) -> None:
        """Draw this episode's path, timing and patience.

        Args:
            rng: the episode's generator.
            p_start: (3,) start position of the hand [m].
            p_goal: (3,) handover point [m].
            R_world_hand: (3, 3) the hand's (constant) orientation.
        """
        c = self.config
        self.p0, self.p1 = np.asarray(p_start, float), np.asarray(p_goal, float)
        d = self.p1 - self.p0
        side = np.cross(d, [0.0, 0.0, 1.0])
        side /= max(np.linalg.norm(side), 1e-9)
        up = np.cross(side, d) / max(np.linalg.norm(d), 1e-9)
        bow = rng.uniform(-1.0, 1.0, 2) * c.curve
        self.pc = 0.5 * (self.p0 + self.p1) + bow[0] * side + bow[1] * up
        self.quat = mat_to_quat(np.asarray(R_world_hand, float))
        self.t_delay = float(rng.uniform(*c.delay_s))
        speed = float(rng.uniform(*c.speed))
        s = np.linspace(0.0, 1.0, 65)[:, None]
        pts = (1 - s) ** 2 * self.p0 + 2 * s * (1 - s) * self.pc + s**2 * self.p1
        length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        self.duration = length / speed
        self.patience = float(rng.uniform(*c.patience_s))
        self.phase = HandPhase.WAIT
        self.t_release = None
        self.t_withdraw: float | None = None
        self._hold_since = None
        self._retract_from = self.p1.copy()
        self._retract_t0 = 0.0

    @property
    def t_arrive(self) -> float:
        """Time the hand reaches the handover point [s]."""
        return self.t_delay + self.duration

    def path_position(self, t: float) -> np.ndarray:
        """(3,) where the plan puts the hand at ``t`` while it still carries the object [m]."""
        s = _min_jerk((t - self.t_delay) / self.duration)
        return (1 - s) ** 2 * self.p0 + 2 * s * (1 - s) * self.pc + s**2 * self.p1

    def place(self, data: mujoco.MjData) -> None:
        """Put the hand at its start and switch the grip on."""
        data.mocap_pos[self._mocap] = self.p0
        data.mocap_quat[self._mocap] = self.quat
        data.eq_active[self._eq] = 1

    def update(self, t: float, data: mujoco.MjData, holding: bool) -> None:
        """Advance the hand to time ``t`` (call before each physics step).

        Args:
            t: simulated time [s].
            data: the simulation data (mocap pose and weld are written).
            holding: both finger pads press on the object now, with it between the fingers.
        """
        c = self.config
        if self.phase in (HandPhase.WAIT, HandPhase.APPROACH, HandPhase.OFFER):
            if holding:
                self._hold_since = t if self._hold_since is None else self._hold_since
                if t - self._hold_since >= c.confirm_s:
                    self._let_go(t, data)
            else:
                self._hold_since = None
        if self.phase in (HandPhase.WAIT, HandPhase.APPROACH, HandPhase.OFFER):
            if t < self.t_delay:
                self.phase = HandPhase.WAIT
            elif t < self.t_arrive:
                self.phase = HandPhase.APPROACH
            elif t < self.t_arrive + self.patience:
                self.phase = HandPhase.OFFER
            else:
                self.phase = HandPhase.WITHDRAW
                self.t_withdraw = t
                self._retract_from, self._retract_t0 = self.path_position(t), t
            if self.phase != HandPhase.WITHDRAW:
                data.mocap_pos[self._mocap] = self.path_position(t)
                return
        # Retreat (with or without the object) towards the start, at retract_speed.
        d = self.p0 - self._retract_from
        dist = float(np.linalg.norm(d))
        moved = min(c.retract_speed * (t - self._retract_t0), dist)
        data.mocap_pos[self._mocap] = self._retract_from + (d / max(dist, 1e-9)) * moved

    def _let_go(self, t: float, data: mujoco.MjData) -> None:
        data.eq_active[self._eq] = 0
        self.phase = HandPhase.RELEASED
        self.t_release = t
        self._retract_from = data.mocap_pos[self._mocap].copy()
        self._retract_t0 = t

    def withdrawn_by(self, t: float) -> float:
        """How far the hand has carried the object back since giving up [m] (0 before)."""
        if self.phase != HandPhase.WITHDRAW:
            return 0.0
        return min(
            self.config.retract_speed * (t - self._retract_t0),
            float(np.linalg.norm(self.p0 - self._retract_from)),
        )
