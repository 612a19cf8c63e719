"""The scene base class: a composed MuJoCo world, its stochastic motion and its success rule.

A scene owns a :class:`~legs_f2f.sim.backend.Simulation` of one embodiment (its own robot or
the floating UMI gripper), draws every random quantity of an episode from one
``numpy.random.Generator`` seeded in :meth:`Scene.reset` (same seed, same episode), moves its
objects and its human with a per-physics-step hook, and scores itself every control period::

    scene = make_scene("carrot_handover", robot="gripper")
    scene.reset(seed=3)
    while not scene.evaluate().done:
        scene.mark_action(scene.time)   # when the policy's first command is applied
        ...                             # command the robot / gripper
        scene.step()                    # one control period (2 ms)
    ev = scene.evaluate()               # success, failure reason, execution time

Execution time is the paper's: from the first action to the moment of success, reported for
successful episodes only. Failure reasons are short words from :data:`FAILURES`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from legs_f2f.models.gripper import STROKE, TCP_OFFSET
from legs_f2f.scenes.contacts import ContactSensor
from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import ComposedScene, ObjectSpec, compose
from legs_f2f.sim.config import SimConfig
from legs_f2f.sim.demo import arm_gravity, pd_hold
from policy.data.store_version import SCENE_VERSIONS
from wbc.robots import RobotSpec, robot_spec
from wbc.se3 import inv_T, mat_to_quat, rotation_angle

FAILURES = (
    "missed",  # never grasped: the object went by / the human took it back
    "dropped",  # grasped, then lost
    "timeout",  # the time limit passed with the task unfinished
    "fell",  # the legged robot's trunk went down
    "unstable",  # the simulation diverged (non-finite or runaway state)
    "slipped",  # held, but moved more than allowed while it had to stay still
    "misplaced",  # held, but not brought to the goal within tolerance
)
GO2_FALL_HEIGHT = 0.15  # [m] trunk height under which the Go2 has fallen
RUNAWAY_SPEED = 50.0  # [m/s] or [rad/s]; any generalised velocity above this is divergence
VIEW_CAMERA = "third_person"  # the scene's own third-person camera (videos)
IMPRATIO = 10.0  # [-] frictional-to-normal constraint impedance ratio of the scenes
GRIPPER_OPEN_WIDTH = STROKE  # [m] width of the floating gripper at reset

# TCP orientations used by the scenes (columns x, y, z of the tcp frame in world):
# approach +x (towards a human in front of the Go2), fingers opening along -y, image down = -z.
R_APPROACH_FORWARD = np.column_stack([(0.0, -1.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)])
# approach -z (top-down over the table), fingers opening along -y, image down = -x (robot side).
R_TOP_DOWN = np.column_stack([(0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0)])


class SceneConfigError(ValueError):
    """Invalid scene configuration or unknown scene / robot name."""


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """Settings every scene has.

    Attributes:
        timeout_s: simulated time after which an unfinished episode fails with ``timeout`` [s].
        sim: physics and camera rates, image size.
    """

    timeout_s: float = 15.0
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        if not 0.5 <= self.timeout_s <= 600.0:
            raise SceneConfigError(f"timeout_s must be in [0.5, 600] s, got {self.timeout_s}")
        if not isinstance(self.sim, SimConfig):
            raise SceneConfigError(f"sim must be a SimConfig, got {type(self.sim).__name__}")


def check_range(name: str, lo_hi: tuple[float, float], lo: float, hi: float) -> None:
    """Raise :class:`SceneConfigError` unless ``lo <= lo_hi[0] <= lo_hi[1] <= hi``."""
    a, b = lo_hi
    if not (np.isfinite(a) and np.isfinite(b) and lo <= a <= b <= hi):
        raise SceneConfigError(f"{name} must satisfy {lo} <= low <= high <= {hi}, got {lo_hi}")


@dataclass(frozen=True, kw_only=True)
class Evaluation:
    """The scene's verdict so far.

    Attributes:
        done: the episode is decided (success or failure).
        success: the success rule held.
        failure: one of :data:`FAILURES`, or None.
        t: simulated time of the verdict (or now, while undecided) [s].
        execution_time_s: first action -> success [s]; None unless successful.
        info: scene-specific figures (e.g. the tape measure's motion during the pull).
    """

    done: bool
    success: bool
    failure: str | None
    t: float
    execution_time_s: float | None
    info: dict = field(default_factory=dict)


#: robot_start_q's solutions, per (scene class, robot)
_START_Q: dict[tuple[str, str], np.ndarray] = {}


def arm_start_q(
    spec: RobotSpec, T_world_base: np.ndarray, T_world_tcp: np.ndarray, iters: int = 300
) -> np.ndarray | None:
    """(nj,) the nominal posture with the arm's joints moved so that the tcp is at
    ``T_world_tcp`` while the base stays at ``T_world_base`` and the legs at their nominal
    angles (PlaCo's kinematics solver, joint limits hard); None if the arm cannot put its
    tcp within 5 mm and 2 degrees of it.
    """
    import placo

    from wbc.placo_model import PlacoModel

    m = PlacoModel(spec, motor_dynamics=False)
    q = np.asarray(spec.nominal_q, dtype=float).copy()
    z3 = np.zeros(3)
    m.write(T_world_base, z3, z3, q, np.zeros_like(q))
    solver = placo.KinematicsSolver(m.robot)
    solver.mask_fbase(True)
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(False)
    tcp = solver.add_frame_task("tcp", T_world_tcp)
    tcp.configure("tcp", "soft", 1.0, 1.0)
    arm = set(spec.arm_joints)
    others = {j: float(q[spec.index((j,))[0]]) for j in m.joints if j not in arm}
    if others:
        hold = solver.add_joints_task()
        hold.set_joints(others)
        hold.configure("not_arm", "hard", 1.0)
    solver.add_regularization_task(1e-6)
    for _ in range(iters):
        solver.solve(True)
        m.robot.update_kinematics()
    T = m.frame("tcp")
    e_p = float(np.linalg.norm(T[:3, 3] - T_world_tcp[:3, 3]))
    e_r = np.degrees(rotation_angle(T[:3, :3], T_world_tcp[:3, :3]))
    if e_p > 5e-3 or e_r > 2.0:
        return None
    q[m.spec_idx] = np.asarray(m.robot.state.q)[7:]
    return q


class Scene(ABC):
    """Base class of a registered scene.

    Subclasses set :attr:`name`, :attr:`robots` (the first is the scene's own robot; every
    scene also lists ``gripper``), :attr:`config_cls`, :attr:`target` (the object the task is
    about: its mask, its pose), and implement the hooks below. :attr:`version` is read from
    :data:`policy.data.store_version.SCENE_VERSIONS` (the one table of scene versions) when
    the subclass is defined.

    Args:
        robot: embodiment (one of :attr:`robots`); default: the scene's own robot.
        config: scene settings (default: ``config_cls()``).

    Raises:
        SceneConfigError: for a robot the scene does not support or a wrong config type.
    """

    name: ClassVar[str]
    robots: ClassVar[tuple[str, ...]]
    config_cls: ClassVar[type[SceneConfig]] = SceneConfig
    target: ClassVar[str]
    look_at: ClassVar[tuple[float, float, float]] = (0.05, 0.0, 0.85)  # [m] VIEW_CAMERA aim
    version: ClassVar[int]  # what a recorded episode of a seed looks like (SCENE_VERSIONS)

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("name")
        if name is None:  # an intermediate base (e.g. the handovers'), not a scene
            return
        if name not in SCENE_VERSIONS:
            raise SceneConfigError(
                f"scene {name!r} has no entry in policy.data.store_version.SCENE_VERSIONS"
            )
        cls.version = SCENE_VERSIONS[name]

    def __init__(self, robot: str | None = None, config: SceneConfig | None = None) -> None:
        robot = self.robots[0] if robot is None else robot
        if robot not in self.robots:
            raise SceneConfigError(
                f"scene {self.name!r} does not support robot {robot!r}; valid robots: "
                f"{', '.join(self.robots)}"
            )
        config = self.config_cls() if config is None else config
        if not isinstance(config, self.config_cls):
            raise SceneConfigError(
                f"scene {self.name!r} takes a {self.config_cls.__name__}, got "
                f"{type(config).__name__}"
            )
        self.robot = robot
        self.config = config
        self.composed: ComposedScene = compose(
            robot, self._objects(), config=config.sim, table=self._table(), extend=self._build
        )
        self.sim = Simulation(self.composed, config.sim)
        self.model, self.data = self.sim.model, self.sim.data
        self.spec = robot_spec(robot) if robot != "gripper" else None
        self.contacts = ContactSensor(self.model, self.composed.object_geoms[self.target])
        self._target_body = self.model.body(self.target).id
        self._bind()
        self.sim.add_pre_step_hook(lambda sim: self._physics_step())
        self.rng: np.random.Generator = np.random.default_rng(0)
        self.seed: int | None = None
        self._t_action: float | None = None
        self._verdict: Evaluation | None = None
        self._info: dict = {}

    def _build(self, spec: mujoco.MjSpec) -> None:
        # Elliptic friction cones with a high impedance ratio: held objects do not creep out
        # of the fingers under a steady pull (MuJoCo's soft pyramidal default lets them).
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = IMPRATIO
        look = np.asarray(self.look_at, float)
        eye = look + np.array([0.55, -1.0, 0.45])
        fwd = (look - eye) / np.linalg.norm(look - eye)
        x = np.cross(fwd, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        spec.worldbody.add_camera(
            name=VIEW_CAMERA, pos=eye.tolist(), xyaxes=[*x, *np.cross(x, fwd)], fovy=50.0
        )
        self._extend(spec)

    # --- hooks for subclasses ----------------------------------------------------------------

    @abstractmethod
    def _objects(self) -> tuple[ObjectSpec, ...]:
        """The scene's objects (the target first)."""

    def _table(self) -> bool | None:
        """Whether to add the table (None: the composer's default for the embodiment)."""
        return None

    def _extend(self, spec: mujoco.MjSpec) -> None:
        """Add what an ObjectSpec cannot say (extra geoms, the human hand, fixtures)."""
        return None

    def _bind(self) -> None:
        """Look up ids in the compiled model (called once after compiling)."""
        return None

    @abstractmethod
    def _sample(self, rng: np.random.Generator) -> None:
        """Draw this episode's random quantities (all randomness goes through ``rng``)."""

    @abstractmethod
    def _place(self) -> None:
        """Put the objects and the human at their initial state (after the physics reset)."""

    def _physics_step(self) -> None:
        """Scene motion before each physics step (human, motors, disturbances)."""
        return None

    @abstractmethod
    def _score(self) -> tuple | None:
        """Called every control period: ``(True, None)`` on success, ``(False, reason)`` on
        failure, ``None`` while undecided; a third element, if given, is the time of the
        verdict (e.g. success confirmed now but reached at the release). The base class
        handles timeout, falls and divergence."""

    @classmethod
    @abstractmethod
    def tcp_start(cls) -> np.ndarray:
        """(4, 4) T_world_tcp where the floating gripper starts and the expert looks from.

        A constant of the scene class (it reads nothing of the episode), so the runtime's
        privileged view can give it to the experts.
        """

    # --- public API --------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self.sim.time

    @property
    def target_geoms(self) -> np.ndarray:
        """Geom ids of the target object (its mask)."""
        return self.composed.object_geoms[self.target]

    def reset(self, seed: int) -> None:
        """Start a new episode; everything random in it comes from ``default_rng(seed)``.

        Args:
            seed: integer seed, >= 0.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise SceneConfigError(f"seed must be an int >= 0, got {seed!r}")
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self._t_action = None
        self._verdict = None
        self._info = {}
        self._sample(self.rng)
        if self.robot == "gripper":
            self.sim.reset()
            self._place_gripper(self.tcp_start())
        else:
            q0 = self.robot_start_q()
            self.sim.reset(q0)
            self.sim.robot.write(
                pd_hold(self.spec, q_des=q0, tau_ff=arm_gravity(self.sim, self.spec))
            )
        self._place()
        mujoco.mj_forward(self.model, self.data)

    def robot_start_q(self) -> np.ndarray:
        """(nj,) joint positions an arm robot starts an episode in: the nominal posture with
        the arm's joints solved so that its tcp is at :meth:`tcp_start`, where the floating
        gripper starts (the demonstrations' first view; a policy trained on them sees the
        same scene from the same place on every robot). Solved once per scene class and
        robot. Where the arm cannot reach that pose (within 5 mm and 2 degrees), the nominal
        posture.
        """
        key = (type(self).__name__, self.robot)
        q = _START_Q.get(key)
        if q is None:
            self.sim.reset(self.spec.nominal_q)
            q = arm_start_q(self.spec, self.sim.truth().T_world_base, self.tcp_start())
            if q is None:
                q = np.asarray(self.spec.nominal_q, dtype=float)
            _START_Q[key] = q
        return q.copy()

    def _place_gripper(self, T_world_tcp: np.ndarray) -> None:
        """Put the floating gripper (free body and its mocap target) at a TCP pose, open."""
        T_flange = T_world_tcp.copy()
        T_flange[:3, 3] = T_world_tcp[:3, 3] - TCP_OFFSET * T_world_tcp[:3, 2]
        q = mat_to_quat(T_flange[:3, :3])
        jnt = self.model.body("gripper_base").jntadr[0]
        adr = self.model.jnt_qposadr[jnt]
        self.data.qpos[adr : adr + 3] = T_flange[:3, 3]
        self.data.qpos[adr + 3 : adr + 7] = q
        for j in ("finger_left_joint", "finger_right_joint"):
            self.data.qpos[self.model.joint(j).qposadr[0]] = GRIPPER_OPEN_WIDTH / 2.0
        self.data.mocap_pos[0] = T_flange[:3, 3]
        self.data.mocap_quat[0] = q
        mujoco.mj_forward(self.model, self.data)

    def mark_action(self, t: float) -> None:
        """Record the time of the policy's first action (later calls are ignored)."""
        if self._t_action is None:
            self._t_action = float(t)

    def step(self, n: int = 1) -> Evaluation:
        """Advance ``n`` control periods, scoring after each; returns :meth:`evaluate`."""
        for _ in range(n):
            self.sim.step()
            if self._verdict is None:
                self._judge()
        return self.evaluate()

    def _judge(self) -> None:
        d = self.data
        if (
            not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
            or np.max(np.abs(d.qvel)) > RUNAWAY_SPEED
        ):
            self._decide(False, "unstable")
            return
        if self.robot == "go2_saber" and self.sim.truth().T_world_base[2, 3] < GO2_FALL_HEIGHT:
            self._decide(False, "fell")
            return
        res = self._score()
        if res is not None:
            self._decide(*res)
        elif self.time >= self.config.timeout_s:
            self._decide(False, "timeout")

    def _decide(self, success: bool, failure: str | None, t: float | None = None) -> None:
        if failure is not None and failure not in FAILURES:
            raise ValueError(f"unknown failure reason {failure!r}; valid: {', '.join(FAILURES)}")
        t = self.time if t is None else t
        exe = None
        if success and self._t_action is not None:
            exe = max(0.0, t - self._t_action)
        self._verdict = Evaluation(
            done=True,
            success=success,
            failure=None if success else failure,
            t=t,
            execution_time_s=exe,
            info=dict(self._info),
        )

    def evaluate(self) -> Evaluation:
        """The verdict (``done``) or the state so far (undecided)."""
        if self._verdict is not None:
            return self._verdict
        return Evaluation(
            done=False,
            success=False,
            failure=None,
            t=self.time,
            execution_time_s=None,
            info=dict(self._info),
        )

    def holding(self) -> bool:
        """True when the fingers hold the target object: both pads press on it with the object
        between them (shut fingers whose pads brush it after a close in front of it or beside
        it do not hold it; :meth:`ContactSensor.held_between`)."""
        return self.contacts.held_between(self.data)

    def target_pose(self) -> np.ndarray:
        """(4, 4) T_world_target (ground truth)."""
        t = np.eye(4)
        t[:3, :3] = self.data.xmat[self._target_body].reshape(3, 3)
        t[:3, 3] = self.data.xpos[self._target_body]
        return t

    def target_velocity(self) -> np.ndarray:
        """(6,) target velocity: linear of the body origin in world [m/s], angular [rad/s]."""
        v = np.zeros(6)
        mujoco.mj_objectVelocity(
            self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self._target_body, v, 0
        )
        return np.concatenate([v[3:], v[:3]])

    def tcp_pose(self) -> np.ndarray:
        """(4, 4) T_world_tcp (ground truth)."""
        return self.sim.truth().T_world_tcp

    def close(self) -> None:
        """Release the renderers."""
        self.sim.close()


def relative(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """(4, 4) T_a_b from two world poses."""
    return inv_T(T_a) @ T_b


__all__ = [
    "FAILURES",
    "R_APPROACH_FORWARD",
    "R_TOP_DOWN",
    "Evaluation",
    "Scene",
    "SceneConfig",
    "SceneConfigError",
    "check_range",
    "relative",
]
