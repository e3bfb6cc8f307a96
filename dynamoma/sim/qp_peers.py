"""pink and mink as peers of the whole-body QP in ``dynamoma bench-qp --peers``.

Both libraries solve the same differential-IK problem as :mod:`dynamoma.control` from the
same robot description: pink (``pin-pink``) on the Pinocchio model of
:class:`~dynamoma.kinematics.RobotModel`, mink on a MuJoCo model built from the same URDF
(:func:`dynamoma.sim.robot_spec.robot_spec`; this module lives in ``sim`` because mink
needs MuJoCo). Install them with ``pip install -e '.[peers]'``.

Set up as close to our controller as they allow:

* the base is their planar base (x, y, yaw: Pinocchio's planar root joint, MuJoCo's
  ``base_x``/``base_y``/``base_yaw`` joints), the fingers locked, so 9 variables (ours: 8);
* a frame task on the tcp with our weights (position 1, orientation 0.5, gain 1), a
  posture task on the arm (0.03, gain 0.02), Tikhonov damping 1e-5, joint position
  limits and velocity limits (arm: the URDF's; base: ``v_max`` on each planar axis,
  ``omega_max`` on the yaw);
* solved with DAQP through ``qpsolvers``, as our default is DAQP.

Neither has a differential drive: out of the box the planar base also moves sideways
(``no_slip=False``, "holonomic"). With ``no_slip=True`` a hard equality
``lateral base velocity = 0`` is added through the library's own ``constraints``
argument (a one-row task), which makes the base a differential drive. The feedback
task gains and limits are theirs; the base/arm regularisation blend, speed caps, floor
rows and self-clearance rows of ours have no counterpart.

Each peer follows the protocol of :mod:`dynamoma.control.bench`: ``prepare(T, twist)``
(untimed: converts the target), ``solve(prepared, dt)`` (timed: kinematics at the current
configuration, set the target, build and solve the QP), ``apply(dt)`` (untimed: integrate),
``tcp_pose()`` and ``base_velocity()``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PinkPeer", "MinkPeer", "make_peers", "peers_available", "PEERS_INSTALL"]

#: How to install the peers (printed when they are missing).
PEERS_INSTALL = "pip install -e '.[peers]'   (pin-pink==4.4.0, mink==1.3.0)"

_POSITION_COST, _ORIENTATION_COST = 1.0, 0.5
_POSTURE_COST, _POSTURE_GAIN = 0.03, 0.02
_DAMPING = 1e-5


def peers_available() -> str | None:
    """``None`` when pink and mink import, else a message saying what is missing and how
    to install it."""
    missing = []
    for mod, dist in (("pink", "pin-pink"), ("mink", "mink")):
        try:
            __import__(mod)
        except ImportError as exc:
            missing.append(f"{dist} ({exc})")
    if not missing:
        return None
    return f"bench-qp --peers needs the optional peers: missing {', '.join(missing)}; install with: {PEERS_INSTALL}"


class PinkPeer:
    """pink 4.4 on the Pinocchio model of ``robot`` (fingers locked: planar base + arm)."""

    def __init__(self, robot, no_slip: bool = False, solver: str = "daqp") -> None:
        import pinocchio as pin
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        self._pin, self._pink = pin, pink
        self.robot, self.solver, self.no_slip = robot, solver, bool(no_slip)
        self.name = "pink_noslip" if no_slip else "pink"
        full = robot.model
        q_full = robot.to_pinocchio(robot.ready())
        lock = [full.getJointId(j) for j in robot.gripper_joints]
        self.model = pin.buildReducedModel(full, lock, q_full)
        self.data = self.model.createData()
        self.variables = self.model.nv
        # Our q's joints, at their places in the reduced configuration.
        self._arm_iq = [self.model.joints[self.model.getJointId(j)].idx_q for j in robot.arm_joints]
        q0 = self._to_pin(robot.ready())
        self.configuration = pink.Configuration(self.model, self.data, q0)
        self.q = q0
        self.frame = robot.frames.tcp
        self.tcp_task = FrameTask(self.frame, position_cost=_POSITION_COST, orientation_cost=_ORIENTATION_COST, gain=1.0)
        self.posture = PostureTask(cost=_POSTURE_COST, gain=_POSTURE_GAIN)
        self.posture.set_target(q0)
        b = robot.base
        vmax = np.concatenate([[b.v_max, b.v_max, b.omega_max], robot.arm_velocity_limit])
        self.limits = [ConfigurationLimit(self.model), VelocityLimit(self.model, vmax)]
        self.constraints = [_pink_no_lateral_task(self.model.nv)] if no_slip else None
        self.velocity = np.zeros(self.model.nv)

    def _to_pin(self, q: np.ndarray) -> np.ndarray:
        out = self._pin.neutral(self.model)
        out[:4] = q[0], q[1], math.cos(q[2]), math.sin(q[2])
        out[self._arm_iq] = q[self.robot.arm_slice]
        return out

    def prepare(self, T: np.ndarray, twist: np.ndarray | None):
        return self._pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())

    def solve(self, target, dt: float) -> np.ndarray:
        self.configuration.update(self.q)
        self.tcp_task.set_target(target)
        self.velocity = self._pink.solve_ik(
            self.configuration, [self.tcp_task, self.posture], dt, solver=self.solver, damping=_DAMPING,
            limits=self.limits, constraints=self.constraints, safety_break=False,
        )
        return self.velocity

    def apply(self, dt: float) -> None:
        self.q = self.configuration.integrate(self.velocity, dt)

    def tcp_pose(self) -> np.ndarray:
        self.configuration.update(self.q)
        return self.configuration.get_transform_frame_to_world(self.frame).homogeneous

    def base_velocity(self) -> tuple[float, float, float]:
        """``(forward, lateral, yaw rate)`` of the last command (the planar joint's
        tangent is in the base frame)."""
        v = self.velocity
        return float(v[0]), float(v[1]), float(v[2])


def _pink_no_lateral_task(nv: int):
    """A one-row pink task with error 0 and Jacobian ``e_1``: as a constraint, the planar
    joint's lateral velocity (base frame) is zero."""
    from pink.tasks import Task

    class NoLateralVelocity(Task):
        def __init__(self) -> None:
            super().__init__(cost=1.0, gain=1.0)
            self._J = np.zeros((1, nv))
            self._J[0, 1] = 1.0

        def compute_error(self, configuration) -> np.ndarray:
            return np.zeros(1)

        def compute_jacobian(self, configuration) -> np.ndarray:
            return self._J

        def __repr__(self) -> str:
            return "NoLateralVelocity()"

    return NoLateralVelocity()


def _mink_spec(robot):
    """MuJoCo model of ``robot`` for mink: our robot spec, fingers (and their actuators)
    removed."""
    from dynamoma.sim.robot_spec import robot_spec

    spec = robot_spec(robot)
    for j in robot.gripper_joints:
        act = spec.actuator(f"act_{j}")
        if act is not None:
            spec.delete(act)
        spec.delete(spec.joint(j))
    return spec.compile()


class MinkPeer:
    """mink 1.3 on a MuJoCo model of ``robot`` (see the module docstring)."""

    def __init__(self, robot, no_slip: bool = False, solver: str = "daqp", model=None) -> None:
        import mink

        from dynamoma.sim.robot_spec import BASE_JOINTS

        self._mink = mink
        self.robot, self.solver, self.no_slip = robot, solver, bool(no_slip)
        self.name = "mink_noslip" if no_slip else "mink"
        self.model = _mink_spec(robot) if model is None else model
        m = self.model
        self.variables = m.nv
        names = list(BASE_JOINTS) + list(robot.arm_joints)
        self._qadr = np.array([m.joint(n).qposadr[0] for n in names])
        self._vadr = [int(m.joint(n).dofadr[0]) for n in BASE_JOINTS]
        q0 = m.qpos0.copy()
        q0[self._qadr] = robot.ready()[: 3 + robot.n_arm]
        self.configuration = mink.Configuration(m, q0)
        self.q = q0
        self.site = "site_tcp"  # robot_spec puts a site at every frame with a role
        self.tcp_task = mink.FrameTask(self.site, "site", position_cost=_POSITION_COST, orientation_cost=_ORIENTATION_COST, gain=1.0)
        cost = np.full(m.nv, _POSTURE_COST)
        cost[self._vadr] = 0.0  # posture of the arm only
        self.posture = mink.PostureTask(m, cost=cost, gain=_POSTURE_GAIN)
        self.posture.set_target(q0)
        b = robot.base
        vel = {BASE_JOINTS[0]: b.v_max, BASE_JOINTS[1]: b.v_max, BASE_JOINTS[2]: b.omega_max}
        vel.update({j: float(v) for j, v in zip(robot.arm_joints, robot.arm_velocity_limit)})
        self.limits = [mink.ConfigurationLimit(m), mink.VelocityLimit(m, vel)]
        self.constraints = [_mink_no_lateral_task(mink, m.nv, self._vadr, int(self._qadr[2]))] if no_slip else None
        self.velocity = np.zeros(m.nv)
        self._yaw = float(q0[self._qadr[2]])

    def prepare(self, T: np.ndarray, twist: np.ndarray | None):
        return self._mink.SE3.from_matrix(T)

    def solve(self, target, dt: float) -> np.ndarray:
        self.configuration.update(self.q)
        self._yaw = float(self.q[self._qadr[2]])  # the base heading the command is for
        self.tcp_task.set_target(target)
        self.velocity = self._mink.solve_ik(
            self.configuration, [self.tcp_task, self.posture], dt, self.solver, damping=_DAMPING,
            limits=self.limits, constraints=self.constraints,
        )
        return self.velocity

    def apply(self, dt: float) -> None:
        self.q = self.configuration.integrate(self.velocity, dt)

    def tcp_pose(self) -> np.ndarray:
        self.configuration.update(self.q)
        return self.configuration.get_transform_frame_to_world(self.site, "site").as_matrix()

    def base_velocity(self) -> tuple[float, float, float]:
        """``(forward, lateral, yaw rate)`` of the last command (the slide joints move in
        world axes: rotated into the base frame)."""
        vx, vy, w = (float(self.velocity[i]) for i in self._vadr)
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        return c * vx + s * vy, -s * vx + c * vy, w


def _mink_no_lateral_task(mink, nv: int, vadr: list[int], yaw_qadr: int):
    """A one-row mink task with error 0 and Jacobian ``[-sin th, cos th]`` on the base's
    slide joints: as a constraint, the lateral velocity in the base frame is zero."""

    class NoLateralVelocity(mink.Task):
        def __init__(self) -> None:
            super().__init__(cost=np.ones(1), gain=1.0)

        def compute_error(self, configuration) -> np.ndarray:
            return np.zeros(1)

        def compute_jacobian(self, configuration) -> np.ndarray:
            th = float(configuration.q[yaw_qadr])
            J = np.zeros((1, nv))
            J[0, vadr[0]], J[0, vadr[1]] = -math.sin(th), math.cos(th)
            return J

    return NoLateralVelocity()


def make_peers(robot_factory, no_slip: bool = True) -> list:
    """Fresh peers, each on its own robot model from ``robot_factory()``: pink and mink
    holonomic, and (``no_slip``) each with the no-lateral-velocity constraint. The MuJoCo
    model is compiled once and shared by the two mink peers (each has its own data)."""
    pink_h = PinkPeer(robot_factory())
    mink_h = MinkPeer(robot_factory())
    peers = [pink_h, mink_h]
    if no_slip:
        peers += [PinkPeer(robot_factory(), no_slip=True), MinkPeer(robot_factory(), no_slip=True, model=mink_h.model)]
    return peers
