"""One robot description, written both as URDF (Pinocchio/PlaCo) and as MJCF (MuJoCo).

A robot is a tree of :class:`Body`. Each body is placed in its parent by ``pos`` / ``quat``
(wxyz) and moves relative to it through at most one :class:`Joint` whose axis is given in the
body's own frame. Fixed sub-parts are merged into their body (:func:`merge_inertials`) so
that MuJoCo bodies and Pinocchio joints are one-to-one; named points of interest (feet, TCP,
camera, IMU) are :class:`Frame` s, written as sites in MJCF and as fixed links in URDF.

Everything is plain data: the writers in :mod:`legs_f2f.models.urdf_writer` and
:mod:`legs_f2f.models.mjcf_writer` are the only code that knows either format.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from wbc.se3 import mat_to_quat, quat_to_mat

IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


class DescriptionError(ValueError):
    """An inconsistent robot description (bad inertia, duplicate name, ...)."""


def _vec(v, n: int, what: str) -> tuple[float, ...]:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise DescriptionError(f"{what} must be {n} finite numbers, got {v!r}")
    return tuple(float(x) for x in a)


@dataclass(frozen=True, kw_only=True)
class Inertial:
    """Mass properties of a body, in the body frame.

    Attributes:
        mass: [kg] > 0.
        com: (3,) centre of mass [m].
        inertia: (3, 3) rotational inertia about the COM, body axes [kg·m²]; symmetric
            positive definite and satisfying the triangle inequality.
    """

    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[tuple[float, float, float], ...] = ((0.0,) * 3,) * 3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass) and self.mass > 0.0):
            raise DescriptionError(f"mass must be > 0, got {self.mass}")
        object.__setattr__(self, "com", _vec(self.com, 3, "com"))
        i = np.asarray(self.inertia, dtype=float)
        if i.shape != (3, 3) or not np.allclose(i, i.T, atol=1e-12):
            raise DescriptionError(f"inertia must be a symmetric 3x3 matrix, got {self.inertia}")
        ev = np.linalg.eigvalsh(i)
        if ev[0] <= 0.0:
            raise DescriptionError(f"inertia must be positive definite, eigenvalues {ev}")
        if ev[0] + ev[1] < ev[2] * (1.0 - 1e-9):
            raise DescriptionError(f"inertia violates the triangle inequality, eigenvalues {ev}")
        object.__setattr__(self, "inertia", tuple(tuple(float(x) for x in row) for row in i))

    @property
    def I(self) -> np.ndarray:  # noqa: E743, N802
        """(3, 3) inertia about the COM [kg·m²]."""
        return np.array(self.inertia)

    @classmethod
    def box(cls, mass: float, size: tuple[float, float, float], com=(0.0, 0.0, 0.0)) -> Inertial:
        """Solid box of full extents ``size`` [m]."""
        x, y, z = size
        d = mass / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
        return cls(mass=mass, com=com, inertia=tuple(map(tuple, np.diag(d))))

    @classmethod
    def cylinder(
        cls, mass: float, radius: float, length: float, axis: int = 2, com=(0.0, 0.0, 0.0)
    ) -> Inertial:
        """Solid cylinder along body axis ``axis`` (0 = x, 1 = y, 2 = z)."""
        ia = 0.5 * mass * radius**2
        ir = mass / 12.0 * (3.0 * radius**2 + length**2)
        d = np.full(3, ir)
        d[axis] = ia
        return cls(mass=mass, com=com, inertia=tuple(map(tuple, np.diag(d))))


def merge_inertials(parts: list[tuple[Inertial, np.ndarray]]) -> Inertial:
    """Combine rigidly attached parts into one inertial.

    Args:
        parts: (inertial, T_body_part (4, 4)) pairs; each part's inertial is in its own frame.

    Returns:
        The combined inertial in the body frame (parallel-axis theorem).
    """
    # Python floats, not numpy's matmul: BLAS picks its kernels (FMA or not) by CPU, so the
    # last bit of a product, and then the committed model files, would depend on the machine.
    m = sum(p.mass for p, _ in parts)
    coms = []
    for p, t in parts:
        R = t[:3, :3].tolist()
        coms.append(
            [R[i][0] * p.com[0] + R[i][1] * p.com[1] + R[i][2] * p.com[2] + float(t[i, 3])
             for i in range(3)]
        )  # fmt: skip
    c = [sum(p.mass * ci[k] for (p, _), ci in zip(parts, coms, strict=True)) / m for k in range(3)]
    inertia = [[0.0] * 3 for _ in range(3)]
    for (p, t), ci in zip(parts, coms, strict=True):
        R = t[:3, :3].tolist()
        Ip = [list(row) for row in p.inertia]
        RI = [[sum(R[i][k] * Ip[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        d = [ci[k] - c[k] for k in range(3)]
        dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        for i in range(3):
            for j in range(3):
                rot = sum(RI[i][k] * R[j][k] for k in range(3))
                inertia[i][j] += rot + p.mass * ((dd if i == j else 0.0) - d[i] * d[j])
    sym = tuple(tuple(0.5 * (inertia[i][j] + inertia[j][i]) for j in range(3)) for i in range(3))
    return Inertial(mass=m, com=tuple(c), inertia=sym)


@dataclass(frozen=True, kw_only=True)
class Joint:
    """A 1-DoF joint between a body and its parent.

    Attributes:
        name: unique joint name (the name used in LowState / LowCmd).
        kind: ``"revolute"`` or ``"prismatic"``.
        axis: (3,) unit axis in the child body frame.
        lower, upper: position limits [rad] or [m].
        effort: torque (force) limit [N·m] ([N]).
        velocity: speed limit [rad/s] ([m/s]).
        damping: viscous damping [N·m·s/rad] (MJCF only; the controller models it as zero).
        armature: reflected rotor inertia [kg·m²] (written to MJCF; the controller reads it).
        frictionloss: dry friction [N·m] (MJCF only).
    """

    name: str
    kind: str = "revolute"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = -np.pi
    upper: float = np.pi
    effort: float = 10.0
    velocity: float = 10.0
    damping: float = 0.0
    armature: float = 0.0
    frictionloss: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("revolute", "prismatic"):
            raise DescriptionError(f"joint {self.name}: kind must be revolute or prismatic")
        a = np.array(_vec(self.axis, 3, f"joint {self.name} axis"))
        if abs(np.linalg.norm(a) - 1.0) > 1e-9:
            raise DescriptionError(f"joint {self.name}: axis must be a unit vector, got {a}")
        if not self.lower < self.upper:
            raise DescriptionError(f"joint {self.name}: lower {self.lower} >= upper {self.upper}")
        if self.effort <= 0.0 or self.velocity <= 0.0:
            raise DescriptionError(f"joint {self.name}: effort and velocity limits must be > 0")
        object.__setattr__(self, "axis", tuple(a))


@dataclass(frozen=True, kw_only=True)
class Geom:
    """A shape attached to a body.

    Attributes:
        name: unique name ('' for anonymous).
        kind: ``box`` (size = half extents), ``sphere`` (radius), ``capsule`` / ``cylinder``
            (radius, half length, along the geom's z), or ``mesh`` (``mesh`` = file name).
        size: shape parameters [m], as MuJoCo reads them.
        pos, quat: placement in the body frame (quat wxyz).
        rgba: colour.
        collide: True for a collision shape, False for a visual-only one.
        friction: sliding friction coefficient (collision shapes).
        condim: MuJoCo contact dimensionality (3: sliding friction, 4: + torsional).
    """

    name: str = ""
    kind: str = "box"
    size: tuple[float, ...] = (0.01, 0.01, 0.01)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    mesh: str | None = None
    collide: bool = False
    friction: float = 1.0
    condim: int = 3

    def __post_init__(self) -> None:
        if self.kind not in ("box", "sphere", "capsule", "cylinder", "mesh"):
            raise DescriptionError(f"geom {self.name}: unknown kind {self.kind}")
        if self.kind == "mesh" and not self.mesh:
            raise DescriptionError(f"geom {self.name}: a mesh geom needs a mesh file")
        object.__setattr__(self, "pos", _vec(self.pos, 3, f"geom {self.name} pos"))
        object.__setattr__(self, "quat", _vec(self.quat, 4, f"geom {self.name} quat"))


@dataclass(frozen=True, kw_only=True)
class Frame:
    """A named frame rigidly attached to a body (a site in MJCF, a fixed link in URDF)."""

    name: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos", _vec(self.pos, 3, f"frame {self.name} pos"))
        object.__setattr__(self, "quat", _vec(self.quat, 4, f"frame {self.name} quat"))

    @property
    def T(self) -> np.ndarray:  # noqa: N802
        """(4, 4) T_body_frame."""
        return pose_T(self.pos, self.quat)


@dataclass(frozen=True, kw_only=True)
class Camera:
    """A camera on a body; ``frame`` is its optical frame in OpenCV convention (z forward,
    x right, y down). ``fovy`` is the vertical field of view [deg]."""

    name: str
    frame: str
    fovy: float = 90.0


@dataclass(kw_only=True)
class Body:
    """A rigid body of the tree (mutable while a builder assembles it)."""

    name: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT
    joint: Joint | None = None
    inertial: Inertial | None = None
    geoms: list[Geom] = field(default_factory=list)
    frames: list[Frame] = field(default_factory=list)
    cameras: list[Camera] = field(default_factory=list)
    children: list[Body] = field(default_factory=list)

    @property
    def T(self) -> np.ndarray:  # noqa: N802
        """(4, 4) placement T_parent_body (at zero joint position)."""
        return pose_T(self.pos, self.quat)

    def add(self, child: Body) -> Body:
        """Attach ``child`` and return it."""
        self.children.append(child)
        return child

    def walk(self) -> Iterator[Body]:
        """Depth-first, parent before children, children in insertion order."""
        yield self
        for c in self.children:
            yield from c.walk()


@dataclass(kw_only=True)
class Robot:
    """A complete description.

    Attributes:
        name: robot name.
        root: the root body.
        floating: True for a free-flying base (Go2), False for a fixed base (UR5e).
        meshdir: directory of mesh files, relative to the written model files.
        gripper_joints: joints of the gripper fingers (the controller treats them apart).
        coupled_joints: joint pairs kept equal by a mechanism (MJCF equality; the URDF
            keeps both joints and the controller commands them together).
        exclude_contacts: body pairs whose collision shapes never touch (MJCF only).
    """

    name: str
    root: Body
    floating: bool
    meshdir: str = "meshes"
    gripper_joints: tuple[str, ...] = ()
    coupled_joints: tuple[tuple[str, str], ...] = ()
    exclude_contacts: tuple[tuple[str, str], ...] = ()

    def bodies(self) -> list[Body]:
        return list(self.root.walk())

    def joints(self) -> list[Joint]:
        """Actuated joints in depth-first order (the order of both written models)."""
        return [b.joint for b in self.bodies() if b.joint is not None]

    def frames(self) -> dict[str, tuple[str, Frame]]:
        """Frame name -> (body name, frame)."""
        return {f.name: (b.name, f) for b in self.bodies() for f in b.frames}

    def total_mass(self) -> float:
        return sum(b.inertial.mass for b in self.bodies() if b.inertial is not None)

    def validate(self) -> None:
        """Unique names, cameras referring to existing frames, inertials everywhere they matter."""
        names: set[str] = set()
        for b in self.bodies():
            for n in [b.name] + [f.name for f in b.frames] + ([b.joint.name] if b.joint else []):
                if n in names:
                    raise DescriptionError(f"{self.name}: duplicate name {n!r}")
                names.add(n)
            if b.joint is not None and b.inertial is None:
                raise DescriptionError(f"{self.name}: moving body {b.name} has no inertial")
            for c in b.cameras:
                if c.frame not in {f.name for f in b.frames}:
                    raise DescriptionError(f"camera {c.name}: frame {c.frame} not on {b.name}")
        if self.root.inertial is None:
            raise DescriptionError(f"{self.name}: the root body needs an inertial")


def pose_T(pos, quat) -> np.ndarray:
    """Position (3,) + quaternion wxyz (4,) -> (4, 4)."""
    t = np.eye(4)
    t[:3, :3] = quat_to_mat(np.asarray(quat, dtype=float))
    t[:3, 3] = pos
    return t


def weld(parent: Body, part: Body, T_parent_part: np.ndarray | None = None) -> None:
    """Merge a rigidly attached ``part`` (no joint) into ``parent``.

    The part's mass joins the parent's inertial, its shapes, frames and cameras move onto the
    parent, and its children are re-attached to the parent with their placements composed.
    This keeps MuJoCo bodies and Pinocchio joints one-to-one.

    Args:
        parent: the body that absorbs the part.
        part: the fixed part; ``part.joint`` must be None.
        T_parent_part: (4, 4) placement of the part in the parent; defaults to ``part.T``.
    """
    if part.joint is not None:
        raise DescriptionError(f"cannot weld {part.name}: it has joint {part.joint.name}")
    t = part.T if T_parent_part is None else np.asarray(T_parent_part, dtype=float)

    def moved(pos, quat) -> tuple[tuple[float, ...], tuple[float, ...]]:
        m = t @ pose_T(pos, quat)
        return tuple(m[:3, 3]), tuple(mat_to_quat(m[:3, :3]))

    if part.inertial is not None:
        parts = [(part.inertial, t)]
        if parent.inertial is not None:
            parts.append((parent.inertial, np.eye(4)))
        parent.inertial = merge_inertials(parts)
    for g in part.geoms:
        p, q = moved(g.pos, g.quat)
        parent.geoms.append(dataclasses.replace(g, pos=p, quat=q))
    for f in part.frames:
        p, q = moved(f.pos, f.quat)
        parent.frames.append(Frame(name=f.name, pos=p, quat=q))
    parent.cameras.extend(part.cameras)
    for c in part.children:
        p, q = moved(c.pos, c.quat)
        c.pos, c.quat = p, q
        parent.children.append(c)
