"""Jerk-limited smoothing of a (possibly jumping) tcp target with Ruckig.

:class:`TargetSmoother` holds a filtered pose ``(p_f, R_f)`` with its velocity and
acceleration and, every control step, lets Ruckig move it one step of ``dt`` towards the
latest raw target under velocity, acceleration and jerk limits (time-optimal,
per-axis synchronised; Ruckig's online mode re-plans from the current state each step).

* Position: the three world coordinates, directly.
* Orientation: a rotation-vector offset re-linearised every step. The filter's rotation
  state is ``R_f``; the raw target enters as ``phi* = log(R_f^T R*)`` (body axes of
  ``R_f``), Ruckig moves the offset from 0 towards ``phi*`` and ``R_f <- R_f exp(phi)``.
  The angular velocity and acceleration states are kept in ``R_f``'s body axes (the frame
  turns by at most ``max_angular_velocity * dt`` per step, which this neglects). The
  offset never wraps, since it is recomputed near zero each step.
* ``symmetric=True``: before filtering, the raw target is replaced by whichever of itself
  and its 180-degree flip about the approach axis is closer to ``R_f``, so a target that
  flips between the two equivalent parallel-jaw grasps does not make the tcp spin round.

A raw target twist (if known) becomes Ruckig's target velocity (clipped to the limits), so
a smoothly moving target is followed without lag once reached. If Ruckig reports an
error, the smoother passes the raw target through and re-starts from it (``last_error``).
"""

from __future__ import annotations

import numpy as np

from dynamoma.kinematics.checks import all_finite
from dynamoma.kinematics.rotations import align_grasp_flip, matrix_to_r6, r6_to_matrix, so3_exp, so3_log

__all__ = ["TargetSmoother"]


class TargetSmoother:
    """Online jerk-limited filter of a 4x4 target pose (see the module docstring)."""

    def __init__(
        self,
        dt: float,
        max_linear_velocity: float = 1.0,
        max_linear_acceleration: float = 4.0,
        max_linear_jerk: float = 40.0,
        max_angular_velocity: float = 2.0,
        max_angular_acceleration: float = 8.0,
        max_angular_jerk: float = 80.0,
        symmetric: bool = False,
    ) -> None:
        from ruckig import InputParameter, OutputParameter, Result, Ruckig

        lims = [max_linear_velocity, max_linear_acceleration, max_linear_jerk,
                max_angular_velocity, max_angular_acceleration, max_angular_jerk]
        if not dt > 0 or not all(np.isfinite(x) and x > 0 for x in lims):
            raise ValueError("TargetSmoother: dt and every limit must be positive and finite")
        self.dt = float(dt)
        self.symmetric = bool(symmetric)
        self._otg = Ruckig(6, self.dt)
        self._inp = InputParameter(6)
        self._out = OutputParameter(6)
        self._ok = (Result.Working, Result.Finished)
        self._vmax = np.array([max_linear_velocity] * 3 + [max_angular_velocity] * 3)
        self._inp.max_velocity = self._vmax.tolist()
        self._inp.max_acceleration = [max_linear_acceleration] * 3 + [max_angular_acceleration] * 3
        self._inp.max_jerk = [max_linear_jerk] * 3 + [max_angular_jerk] * 3
        # Never arrive sooner than one step: a time-optimal plan would otherwise overtake a
        # moving target (arrive early, then extrapolate at the target velocity).
        self._inp.minimum_duration = self.dt
        self.pose: np.ndarray | None = None
        self.twist = np.zeros(6)
        self.acceleration = np.zeros(6)
        self.last_error: str | None = None

    @property
    def initialized(self) -> bool:
        return self.pose is not None

    def reset(self, pose: np.ndarray | None = None, twist: np.ndarray | None = None) -> None:
        """Start from ``pose`` (4x4) at rest (or with ``twist``), or forget the state (``None``)."""
        self.pose = None if pose is None else np.array(pose, dtype=float)
        self.twist = np.zeros(6) if twist is None else np.array(twist, dtype=float)
        self.acceleration = np.zeros(6)

    def update(self, target: np.ndarray, target_twist: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance one step towards ``target`` (4x4, world); returns the filtered pose and
        its twist ``[v, w]`` (world axes). The first call starts at ``target`` unless
        :meth:`reset` gave a start pose."""
        T = np.asarray(target, dtype=float)
        if T.shape != (4, 4) or not all_finite(T):
            raise ValueError("TargetSmoother: target must be a finite 4x4 pose")
        if self.pose is None:
            self.reset(T)
            return self.pose.copy(), self.twist.copy()
        Rf = self.pose[:3, :3]
        Rt = T[:3, :3]
        if self.symmetric:
            Rt = align_grasp_flip(Rt, Rf)
        inp = self._inp
        # Angular states in R_f's body axes.
        v_body = np.concatenate([self.twist[:3], Rf.T @ self.twist[3:]])
        a_body = np.concatenate([self.acceleration[:3], Rf.T @ self.acceleration[3:]])
        inp.current_position = [*self.pose[:3, 3], 0.0, 0.0, 0.0]
        inp.current_velocity = v_body.tolist()
        inp.current_acceleration = a_body.tolist()
        inp.target_position = [*T[:3, 3], *so3_log(Rf.T @ Rt)]
        if target_twist is None:
            inp.target_velocity = [0.0] * 6
        else:
            tw = np.asarray(target_twist, dtype=float)
            if tw.shape != (6,) or not all_finite(tw):
                raise ValueError("TargetSmoother: target twist must be 6 finite numbers")
            tb = np.concatenate([tw[:3], Rf.T @ tw[3:]])
            inp.target_velocity = np.clip(tb, -0.999 * self._vmax, 0.999 * self._vmax).tolist()
        inp.target_acceleration = [0.0] * 6
        try:
            res = self._otg.update(inp, self._out)
        except Exception as exc:  # ruckig raises RuckigError on invalid input
            res = exc
        if res not in self._ok:
            self.last_error = str(res)
            self.reset(T)
            return self.pose.copy(), self.twist.copy()
        self.last_error = None
        out = self._out
        pos = np.asarray(out.new_position)
        vel = np.asarray(out.new_velocity)
        acc = np.asarray(out.new_acceleration)
        Rn = r6_to_matrix(matrix_to_r6(Rf @ so3_exp(pos[3:])))  # re-orthonormalised
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = Rn, pos[:3]
        self.pose = P
        self.twist = np.concatenate([vel[:3], Rn @ vel[3:]])
        self.acceleration = np.concatenate([acc[:3], Rn @ acc[3:]])
        return self.pose.copy(), self.twist.copy()
