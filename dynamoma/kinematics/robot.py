"""The mobile manipulator's kinematic model (Pinocchio), independent of any simulator.

Configuration layout (``RobotModel.nq`` entries), used everywhere in ``dynamoma``::

    q = [x, y, theta,  a_1 .. a_n,  w]
         base SE(2)    arm joints   gripper opening (m, distance between the finger pads)

Command / reduced velocity layout (``RobotModel.nu`` entries)::

    u = [v, omega,  da_1 .. da_n]
         forward speed (m/s) and yaw rate (rad/s) of the base, arm joint velocities (rad/s)

The gripper is commanded separately. A differential drive has no lateral velocity in its
own frame; using ``(v, omega)`` as the base's velocity makes that true by construction.
Internally Pinocchio's planar root joint has the tangent ``(vx, vy, omega)`` in the base
frame; :meth:`RobotModel.drive_map` selects ``vx = v`` and sets ``vy = 0``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

import numpy as np
import pinocchio as pin

from dynamoma.kinematics.checks import all_finite

__all__ = ["DiffDriveParams", "CameraIntrinsics", "RobotFrames", "SelfClearanceModel", "RobotModel", "SHIPPED_ROBOT"]

#: The shipped robot's description (URDF + sidecar TOML).
SHIPPED_ROBOT = Path(__file__).resolve().parents[2] / "robots" / "mobile_ur5" / "mobile_ur5.toml"

Reference = Literal["world", "base", "local"]


@dataclass(frozen=True)
class DiffDriveParams:
    """Differential-drive base: geometry (m) and limits (m/s, rad/s)."""

    wheel_radius: float = 0.08
    wheel_separation: float = 0.46
    v_max: float = 1.0
    omega_max: float = 1.5
    wheel_speed_max: float = 15.0

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "wheel_separation", "v_max", "omega_max", "wheel_speed_max"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"DiffDriveParams.{name} must be positive and finite")

    def wheel_speeds(self, v: float, omega: float) -> np.ndarray:
        """Left and right wheel angular speeds (rad/s) for a base command ``(v, omega)``."""
        half = 0.5 * self.wheel_separation
        return np.array([v - omega * half, v + omega * half]) / self.wheel_radius

    def wheel_matrix(self) -> np.ndarray:
        """2x2 matrix ``W`` with ``wheel_speeds = W @ [v, omega]``."""
        half = 0.5 * self.wheel_separation
        return np.array([[1.0, -half], [1.0, half]]) / self.wheel_radius


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the wrist camera (square pixels, principal point at centre).

    The camera frame is OpenCV's optical frame: z forward, x right, y down. ``cx``, ``cy``
    are in continuous image coordinates (the image spans [0, width] x [0, height], pixel
    centres at half-integers); ``dynamoma.perception.PinholeIntrinsics`` indexes pixels by
    their centres instead, so its principal point is ``(width - 1) / 2``.
    """

    width: int = 160
    height: int = 96
    fovy_deg: float = 58.0
    near: float = 0.1
    far: float = 4.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError("camera width and height must be positive")
        if not 0.0 < self.fovy_deg < 180.0:
            raise ValueError("camera fovy_deg must be in (0, 180)")
        if not 0.0 < self.near < self.far:
            raise ValueError("camera depth range needs 0 < near < far")

    @property
    def fy(self) -> float:
        """Focal length in pixels (vertical, equal to the horizontal one)."""
        return 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2.0)

    @property
    def fx(self) -> float:
        return self.fy

    @property
    def cx(self) -> float:
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        return 0.5 * self.height

    @property
    def fovx_deg(self) -> float:
        """Horizontal field of view (degrees)."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    def matrix(self) -> np.ndarray:
        """3x3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class RobotFrames:
    """Names of the frames with a role, as they appear in the URDF."""

    base: str = "base_link"
    arm_base: str = "arm_base_link"
    flange: str = "tool0"
    tcp: str = "tcp"
    camera: str = "camera_optical"


@dataclass(frozen=True)
class SelfClearanceModel:
    """Parts of the robot that its joint limits alone do not keep apart, as simple shapes.

    * ``spheres``: ``(frame, radius[, name])``, a sphere (m) about a frame's origin (a
      wrist camera's housing, a wrist link, the gripper);
    * ``capsules``: ``(frame_a, frame_b, radius[, name])``, a capsule (m) about the
      segment between two frames' origins (a forearm); ``frame_a == frame_b`` is a sphere
      that is kept clear *of*;
    * ``boxes``: ``(frame, [hx, hy, hz][, name])``, a box of those half sizes (m) centred
      on a frame's origin along its axes (a base deck);
    * ``frames``: ``{name: [parent_frame, x, y, z]}``, points fixed in another frame
      (m, that frame's axes) added to the kinematic model, where a shape needs a centre
      or an end that no link frame has;
    * ``pairs``: ``(sphere name, capsule or box name)``, the pairs kept apart; empty (the
      default): every sphere with every capsule and box.

    A sphere's name defaults to its frame, a capsule's to ``"frame_a-frame_b"``, a box's
    to its frame. After construction every field is a tuple of normalised entries:
    ``(frame, radius, name)``, ``(frame_a, frame_b, radius, name)``, ``(frame, (hx, hy,
    hz), name)``, ``(name, parent_frame, (x, y, z))`` and ``(sphere, other)``. The
    whole-body controller keeps each pair apart
    (:class:`dynamoma.control.clearance.SelfClearance`). Empty by default: no rows.
    """

    spheres: tuple = ()
    capsules: tuple = ()
    boxes: tuple = ()
    frames: dict | tuple = field(default_factory=dict)
    pairs: tuple = ()

    def __post_init__(self) -> None:
        def entries(rows, n: int, what: str, form: str):
            out = []
            for row in rows:
                row = list(row) if isinstance(row, (list, tuple)) else [row]
                if len(row) not in (n, n + 1):
                    raise ValueError(f"self clearance: {what} are {form}, got {row!r}")
                out.append(row)
            return out

        try:
            spheres = tuple((str(f), float(r), str(rest[0]) if rest else str(f))
                            for f, r, *rest in entries(self.spheres, 2, "spheres", "[frame, radius(, name)]"))
            capsules = tuple((str(a), str(b), float(r), str(rest[0]) if rest else f"{a}-{b}")
                             for a, b, r, *rest in entries(self.capsules, 3, "capsules",
                                                           "[frame_a, frame_b, radius(, name)]"))
            boxes = tuple((str(f), tuple(float(x) for x in h), str(rest[0]) if rest else str(f))
                          for f, h, *rest in entries(self.boxes, 2, "boxes", "[frame, [hx, hy, hz](, name)]"))
            frames = tuple((str(k), str(v[0]), tuple(float(x) for x in v[1:])) for k, v in dict(self.frames).items())
            pairs = tuple((str(a), str(b)) for a, b in self.pairs)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"self clearance: spheres are [frame, radius(, name)], capsules [frame_a, frame_b, "
                             f"radius(, name)], boxes [frame, [hx, hy, hz](, name)], frames {{name = [parent, x, y, "
                             f"z]}}, pairs [sphere, capsule or box]: {exc}") from None
        for r in [s[1] for s in spheres] + [c[2] for c in capsules] + [x for b in boxes for x in b[1]]:
            if not (math.isfinite(r) and r >= 0.0):
                raise ValueError(f"self clearance: radii and half sizes must be finite and >= 0, got {r}")
        if any(len(b[1]) != 3 for b in boxes):
            raise ValueError("self clearance: a box has three half sizes [hx, hy, hz]")
        if any(len(f[2]) != 3 or not all(math.isfinite(x) for x in f[2]) for f in frames):
            raise ValueError(f"self clearance: frames are {{name = [parent_frame, x, y, z]}} (finite), got {frames}")
        names = [s[2] for s in spheres], [c[3] for c in capsules] + [b[2] for b in boxes]
        for kind, ns in zip(("sphere", "capsule or box"), names):
            dup = sorted({n for n in ns if ns.count(n) > 1})
            if dup:
                raise ValueError(f"self clearance: {kind} names must be unique, repeated: {dup} (name them)")
        for a, b in pairs:
            if a not in names[0] or b not in names[1]:
                raise ValueError(f"self clearance: pair ({a!r}, {b!r}) names no sphere {a!r} (known: {names[0]}) "
                                 f"or no capsule or box {b!r} (known: {names[1]})")
        for k, v in (("spheres", spheres), ("capsules", capsules), ("boxes", boxes), ("frames", frames),
                     ("pairs", pairs)):
            object.__setattr__(self, k, v)

    def frame_names(self) -> set[str]:
        """Every frame a shape is attached to."""
        return {s[0] for s in self.spheres} | {f for c in self.capsules for f in c[:2]} | {b[0] for b in self.boxes}

    def pair_list(self) -> list[tuple[tuple, tuple]]:
        """``(sphere, other)`` entries of every pair kept apart, in the order of ``pairs``
        (or spheres by capsules then boxes)."""
        others = {c[3]: c for c in self.capsules} | {b[2]: b for b in self.boxes}
        spheres = {s[2]: s for s in self.spheres}
        if self.pairs:
            return [(spheres[a], others[b]) for a, b in self.pairs]
        return [(s, o) for s in self.spheres for o in others.values()]


def _finite_vector(x: np.ndarray | Sequence[float], n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if not all_finite(a):
        raise ValueError(f"{name} contains NaN or inf: {a}")
    return a


class RobotModel:
    """Kinematics of a differential-drive mobile manipulator (see the module docstring).

    Build it with :meth:`shipped` (the mobile UR5 of ``robots/``), :meth:`from_config` (a
    TOML sidecar naming a URDF) or :meth:`from_urdf` (a URDF plus frame and joint names).
    The URDF's root link is the base; a planar joint to the world is added here.
    """

    def __init__(
        self,
        urdf_path: str | Path,
        arm_joints: Sequence[str],
        gripper_joints: Sequence[str] = (),
        frames: RobotFrames = RobotFrames(),
        base: DiffDriveParams = DiffDriveParams(),
        camera: CameraIntrinsics = CameraIntrinsics(),
        ready: Sequence[float] | None = None,
        package_dirs: Sequence[str | Path] | None = None,
        clearance: SelfClearanceModel = SelfClearanceModel(),
    ) -> None:
        path = Path(urdf_path)
        if not path.is_file():
            raise FileNotFoundError(f"robot description not found: {path}")
        try:
            self.model: pin.Model = pin.buildModelFromUrdf(str(path), pin.JointModelPlanar())
        except Exception as exc:  # urdfdom's own messages are terse: name the file.
            raise ValueError(f"cannot parse robot description {path}: {exc}") from exc
        self.urdf_path = path
        self.package_dirs = [str(p) for p in (package_dirs or default_package_dirs())]
        self._add_points(clearance.frames, path.name)
        self.data: pin.Data = self.model.createData()
        self.frames = frames
        self.base = base
        self.camera = camera
        self.clearance = clearance

        for role, name in vars(frames).items():
            if not self.model.existFrame(name):
                raise ValueError(f"{path.name}: frame {name!r} (role {role!r}) not in the URDF")
        for name in clearance.frame_names():
            if not self.model.existFrame(name):
                raise ValueError(f"{path.name}: self-clearance frame {name!r} not in the URDF "
                                 "(nor among [clearance] frames)")
        self.arm_joints = tuple(arm_joints)
        self.gripper_joints = tuple(gripper_joints)
        arm_iq, arm_iv = self._joint_indices(self.arm_joints, "arm")
        grip_iq, _ = self._joint_indices(self.gripper_joints, "gripper")
        self._arm_iq, self._arm_iv = np.array(arm_iq, dtype=np.int64), np.array(arm_iv, dtype=np.int64)
        self._grip_iq = np.array(grip_iq, dtype=np.int64)
        # Tangent columns of u = [v, omega, arm]: the planar joint's vx and omega, the arm.
        self._u_columns = np.array([0, 2, *arm_iv], dtype=np.int64)
        self._pin_neutral = pin.neutral(self.model)
        self.n_arm = len(self.arm_joints)
        self.nq = 3 + self.n_arm + 1
        self.nu = 2 + self.n_arm

        lo = self.model.lowerPositionLimit[self._arm_iq]
        hi = self.model.upperPositionLimit[self._arm_iq]
        self.arm_lower = np.array(lo, dtype=float)
        self.arm_upper = np.array(hi, dtype=float)
        self.arm_velocity_limit = np.array(self.model.velocityLimit[self._arm_iv], dtype=float)
        self.gripper_max = float(self.model.upperPositionLimit[self._grip_iq].sum())
        neutral_arm = np.clip(np.zeros(self.n_arm), self.arm_lower, self.arm_upper)
        self._neutral = np.concatenate([np.zeros(3), neutral_arm, [0.0]])
        if ready is None:
            self._ready = self._neutral.copy()
        else:
            ready_arm = _finite_vector(ready, self.n_arm, "ready posture")
            if np.any(ready_arm < self.arm_lower) or np.any(ready_arm > self.arm_upper):
                raise ValueError("ready posture is outside the arm joint limits")
            self._ready = np.concatenate([np.zeros(3), ready_arm, [self.gripper_max]])
        self._fid: dict[str, int] = {}

    def _add_points(self, points, where: str) -> None:
        """Add the operational frames ``(name, parent_frame, (x, y, z))`` to the model."""
        for name, parent, xyz in points:
            if self.model.existFrame(name):
                raise ValueError(f"{where}: [clearance] frame {name!r} exists already")
            if not self.model.existFrame(parent):
                raise ValueError(f"{where}: [clearance] frame {name!r}: parent frame {parent!r} not in the URDF")
            pf = self.model.getFrameId(parent)
            up = self.model.frames[pf]
            placement = up.placement * pin.SE3(np.eye(3), np.array(xyz, dtype=float))
            self.model.addFrame(pin.Frame(name, up.parentJoint, pf, placement, pin.FrameType.OP_FRAME))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def shipped(cls) -> "RobotModel":
        """The mobile UR5 shipped in ``robots/mobile_ur5``."""
        return cls.from_config(SHIPPED_ROBOT)

    @classmethod
    def from_config(cls, toml_path: str | Path) -> "RobotModel":
        """Load a robot from a TOML sidecar (see ``robots/mobile_ur5/mobile_ur5.toml``)."""
        path = Path(toml_path)
        if not path.is_file():
            raise FileNotFoundError(f"robot config not found: {path}")
        try:
            cfg = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: invalid TOML: {exc}") from exc
        known = {"urdf", "frames", "joints", "base", "camera", "postures", "clearance"}
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}; expected {sorted(known)}")
        if "urdf" not in cfg or "joints" not in cfg or "arm" not in cfg["joints"]:
            raise ValueError(f"{path}: needs 'urdf' and [joints] arm = [...]")

        def section(name: str, kind: type):
            try:
                return kind(**cfg.get(name, {}))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}: bad [{name}] section: {exc}") from exc

        return cls(
            urdf_path=path.parent / cfg["urdf"],
            arm_joints=cfg["joints"]["arm"],
            gripper_joints=cfg["joints"].get("gripper", ()),
            frames=section("frames", RobotFrames),
            base=section("base", DiffDriveParams),
            camera=section("camera", CameraIntrinsics),
            ready=cfg.get("postures", {}).get("ready"),
            clearance=section("clearance", SelfClearanceModel),
        )

    @classmethod
    def from_urdf(cls, urdf_path: str | Path, arm_joints: Sequence[str], **kwargs) -> "RobotModel":
        """Load a user's robot: a URDF whose root link is the base, and its arm joints.

        Keyword arguments are those of :class:`RobotModel` (frames, base, camera, ...).
        """
        return cls(urdf_path, arm_joints, **kwargs)

    def _joint_indices(self, names: Sequence[str], role: str) -> tuple[list[int], list[int]]:
        iq, iv = [], []
        for name in names:
            if not self.model.existJointName(name):
                raise ValueError(f"{self.urdf_path.name}: {role} joint {name!r} not in the URDF")
            j = self.model.joints[self.model.getJointId(name)]
            if j.nq != 1:
                raise ValueError(f"{role} joint {name!r} must have one degree of freedom")
            iq.append(j.idx_q)
            iv.append(j.idx_v)
        return iq, iv

    # ------------------------------------------------------------------ postures & limits
    def neutral(self) -> np.ndarray:
        """All zeros (arm joints clipped into their limits), gripper closed."""
        return self._neutral.copy()

    def ready(self) -> np.ndarray:
        """The 'ready' posture at the world origin, gripper open."""
        return self._ready.copy()

    @property
    def arm_slice(self) -> slice:
        """Indices of the arm joints in ``q``."""
        return slice(3, 3 + self.n_arm)

    @property
    def frame_names(self) -> list[str]:
        """All frame names of the Pinocchio model (links, joints and fixed frames)."""
        return [f.name for f in self.model.frames if f.name != "universe"]

    def link_names(self) -> list[str]:
        """Names of the URDF links (bodies)."""
        return [f.name for f in self.model.frames if f.type == pin.FrameType.BODY]

    def check_q(self, q: np.ndarray | Sequence[float]) -> np.ndarray:
        """Validate a configuration: right length, finite. Returns it as a float array."""
        return _finite_vector(q, self.nq, "configuration q")

    def check_u(self, u: np.ndarray | Sequence[float]) -> np.ndarray:
        """Validate a command ``[v, omega, arm velocities]``: right length, finite."""
        return _finite_vector(u, self.nu, "command u")

    def random_configuration(self, rng: np.random.Generator, base_radius: float = 2.0) -> np.ndarray:
        """A configuration drawn uniformly in the limits (base within ``base_radius`` m)."""
        q = np.empty(self.nq)
        q[:2] = rng.uniform(-base_radius, base_radius, 2)
        q[2] = rng.uniform(-np.pi, np.pi)
        q[self.arm_slice] = rng.uniform(self.arm_lower, self.arm_upper)
        q[-1] = rng.uniform(0.0, self.gripper_max)
        return q

    # ------------------------------------------------------------------ conversions
    def to_pinocchio(self, q: np.ndarray | Sequence[float]) -> np.ndarray:
        """Pinocchio configuration ``[x, y, cos, sin, ..., fingers]`` of ``q``."""
        q = self.check_q(q)
        qp = self._pin_neutral.copy()
        qp[:4] = q[0], q[1], math.cos(q[2]), math.sin(q[2])
        qp[self._arm_iq] = q[3 : 3 + self.n_arm]
        if len(self._grip_iq):
            qp[self._grip_iq] = q[-1] / len(self._grip_iq)
        return qp

    def drive_map(self, q: np.ndarray | Sequence[float] | None = None) -> np.ndarray:
        """Matrix ``S`` (nv x nu) mapping ``u = [v, omega, da]`` to Pinocchio's tangent.

        Pinocchio's planar joint velocity is ``(vx, vy, omega)`` in the base frame, so
        ``S`` is constant: ``vx = v``, ``vy = 0`` (no lateral slip), fingers zero.
        """
        S = np.zeros((self.model.nv, self.nu))
        S[self._u_columns, np.arange(self.nu)] = 1.0
        return S

    def qdot(self, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Time derivative of ``q`` (gripper excluded: 0) under the command ``u``."""
        q, u = self.check_q(q), self.check_u(u)
        out = np.zeros(self.nq)
        out[0], out[1], out[2] = u[0] * math.cos(q[2]), u[0] * math.sin(q[2]), u[1]
        out[self.arm_slice] = u[2:]
        return out

    def integrate(self, q: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """Configuration after applying ``u`` for ``dt`` seconds (exact unicycle arc)."""
        q, u = self.check_q(q), self.check_u(u)
        v, w, th = u[0], u[1], q[2]
        out = q.copy()
        dth = w * dt
        if abs(dth) < 1e-9:
            # Straight-line limit of the arc (second order in dth).
            out[0] += v * dt * (math.cos(th) - 0.5 * dth * math.sin(th))
            out[1] += v * dt * (math.sin(th) + 0.5 * dth * math.cos(th))
        else:
            r = v / w
            out[0] += r * (math.sin(th + dth) - math.sin(th))
            out[1] += r * (math.cos(th) - math.cos(th + dth))
        out[2] = th + dth
        out[self.arm_slice] += u[2:] * dt
        return out

    # ------------------------------------------------------------------ kinematics
    def frame_id(self, name: str) -> int:
        """Pinocchio frame index of ``name`` (raises ``ValueError`` with close names)."""
        fid = self._fid.get(name)
        if fid is None:
            if not self.model.existFrame(name):
                import difflib

                close = difflib.get_close_matches(name, self.frame_names, n=5)
                raise ValueError(f"unknown frame {name!r}; close matches: {close}")
            fid = self._fid[name] = self.model.getFrameId(name)
        return fid

    def update(self, q: np.ndarray | Sequence[float]) -> None:
        """Compute forward kinematics and joint Jacobians for ``q`` (cached in ``data``)."""
        pin.computeJointJacobians(self.model, self.data, self.to_pinocchio(q))
        pin.updateFramePlacements(self.model, self.data)

    def pose(self, frame: str, q: np.ndarray | None = None, reference: Reference = "world") -> np.ndarray:
        """4x4 pose of ``frame`` in the world (``"world"``) or base (``"base"``) frame.

        With ``q=None`` the kinematics of the last :meth:`update` are used.
        """
        fid = self.frame_id(frame)
        if q is not None:
            self.update(q)
        T = self.data.oMf[fid].homogeneous
        if reference == "world":
            return T.copy()
        if reference == "base":
            return self.data.oMf[self.frame_id(self.frames.base)].actInv(self.data.oMf[fid]).homogeneous
        raise ValueError(f"unknown reference {reference!r}; use 'world' or 'base'")

    def jacobian(self, frame: str, q: np.ndarray | None = None, reference: Reference = "world") -> np.ndarray:
        """6 x nu Jacobian of ``frame`` with respect to the command ``u = [v, omega, da]``.

        Rows are ``[linear; angular]`` velocity of the frame's origin, expressed in the
        world axes (``"world"``: Pinocchio's LOCAL_WORLD_ALIGNED) or in the frame's own
        axes (``"local"``). With ``q=None`` the kinematics of the last :meth:`update` are
        used.
        """
        fid = self.frame_id(frame)
        if q is not None:
            self.update(q)
        rf = {"world": pin.LOCAL_WORLD_ALIGNED, "local": pin.LOCAL}.get(reference)
        if rf is None:
            raise ValueError(f"unknown Jacobian reference {reference!r}; use 'world' or 'local'")
        J = pin.getFrameJacobian(self.model, self.data, fid, rf)
        # Columns of the planar joint (vx, omega) and of the arm; vy and fingers dropped.
        return J.take(self._u_columns, axis=1)

    def __repr__(self) -> str:
        return f"RobotModel({self.urdf_path.name}, nq={self.nq}, nu={self.nu})"


def default_package_dirs() -> list[str]:
    """Folders that hold ``package://`` resources: example-robot-data's share folder."""
    import importlib.util

    dirs = []
    spec = importlib.util.find_spec("cmeel")
    if spec is not None and spec.submodule_search_locations:
        share = Path(list(spec.submodule_search_locations)[0]).parent / "cmeel.prefix" / "share"
        if share.is_dir():
            dirs.append(str(share))
    return dirs


def resolve_package_uri(uri: str, package_dirs: Sequence[str]) -> Path:
    """Absolute path of a ``package://pkg/rel`` or plain file URI; ``FileNotFoundError`` if absent."""
    if uri.startswith("package://"):
        rel = uri[len("package://"):]
        for d in package_dirs:
            p = Path(d) / rel
            if p.is_file():
                return p
        raise FileNotFoundError(
            f"cannot resolve {uri} in {list(package_dirs)}: is example-robot-data installed?"
        )
    p = Path(uri.removeprefix("file://"))
    if not p.is_file():
        raise FileNotFoundError(f"mesh file not found: {p}")
    return p
