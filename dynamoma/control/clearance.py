"""Self-clearance rows of the whole-body QP: parts of the robot that its joint limits do
not keep apart (a wrist camera against the forearm) stay apart.

The parts are simple shapes named in the robot's description
(:class:`dynamoma.kinematics.robot.SelfClearanceModel`): spheres about frame origins and
capsules about the segment between two frame origins. For a sphere (centre ``p``, radius
``r_s``) and a capsule (segment ``a b``, radius ``r_c``), with ``c`` the segment's point
nearest ``p`` and ``n`` the unit vector from ``c`` to ``p``, the clearance is
``d = |p - c| - r_s - r_c - margin`` and its rate ``n^T (J_p - J_c) u``, where
``J_c = (1 - s) J_a + s J_b`` for ``c = a + s (b - a)`` (exact: the velocity of a point
of a rigid body is affine in the point). The row is

    -n^T (J_p - J_c) u <= gain * max(d, 0) / dt,

the same form as the floor rows (:class:`~dynamoma.control.limits.FloorClearance`): in one
step the pair closes at most the fraction ``gain`` of its clearance, a pair at or inside
the margin may not close further, and ``u = 0`` always satisfies the row. Pairs farther
apart than ``activation`` are left out (row 0, ``h = inf``): such a row could bind only
at a closing speed above ``gain * activation / dt`` (1.25 m/s with the defaults), beyond
what the wrist joints produce (3.2 rad/s at a lever of at most about 0.25 m). On a solver
failure the rows are made soft with the floor rows (``StepInfo.relaxed`` "floor").
"""

from __future__ import annotations

import math

import numpy as np

from dynamoma.control.limits import Limit

__all__ = ["SelfClearance"]


class SelfClearance(Limit):
    """One linearised row per (sphere, capsule) pair of ``robot.clearance`` (module doc)."""

    name = "clearance"
    is_box = False

    def __init__(self, robot, margin: float = 0.0, gain: float = 0.5, activation: float = 0.05) -> None:
        model = robot.clearance
        if not model.spheres or not model.capsules:
            raise ValueError("SelfClearance needs at least one sphere and one capsule in robot.clearance")
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"SelfClearance gain must be in (0, 1], got {gain}")
        if not (math.isfinite(margin) and margin >= 0 and math.isfinite(activation) and activation >= 0):
            raise ValueError("SelfClearance margin and activation must be finite and >= 0")
        for f in {s[0] for s in model.spheres} | {f for c in model.capsules for f in c[:2]}:
            robot.frame_id(f)  # unknown names raise with close matches
        self.margin, self.gain, self.activation = float(margin), float(gain), float(activation)
        self.pairs = [(sf, rs, a, b, rc) for sf, rs in model.spheres for a, b, rc in model.capsules]
        n = len(self.pairs)
        self._G_far = np.zeros((n, robot.nu))
        self._h_far = np.full(n, np.inf)
        self._G_far.setflags(write=False)
        self._h_far.setflags(write=False)
        self._names = [f"{self.name}:{sf}:{a}-{b}" for sf, _, a, b, _ in self.pairs]

    def clearances(self, state) -> np.ndarray:
        """Each pair's clearance ``d`` (m, beyond the margin; negative inside it)."""
        return np.array([self._pair(state, *pair)[0] for pair in self.pairs])

    def _pair(self, state, sf, rs, a, b, rc):
        """``(d, s, n)``: clearance, the nearest point's place ``s`` on the segment and the
        unit vector from it to the sphere's centre (``None`` where they coincide). On
        Python floats: three-vector arithmetic is cheaper there than in numpy."""
        px, py, pz = state.translation(sf).tolist()
        ax, ay, az = state.translation(a).tolist()
        bx, by, bz = state.translation(b).tolist()
        ux, uy, uz = bx - ax, by - ay, bz - az
        L2 = ux * ux + uy * uy + uz * uz
        s = 0.0 if L2 <= 0.0 else min(max(((px - ax) * ux + (py - ay) * uy + (pz - az) * uz) / L2, 0.0), 1.0)
        wx, wy, wz = px - ax - s * ux, py - ay - s * uy, pz - az - s * uz
        dist = math.sqrt(wx * wx + wy * wy + wz * wz)
        n = None if dist < 1e-9 else np.array([wx / dist, wy / dist, wz / dist])
        return dist - rs - rc - self.margin, s, n

    def inequalities(self, state, dt, previous):
        G = h = None
        for i, (sf, rs, a, b, rc) in enumerate(self.pairs):
            d, s, n = self._pair(state, sf, rs, a, b, rc)
            if d > self.activation or n is None:
                continue  # far apart, or no direction to keep them apart along
            if G is None:
                G, h = np.zeros_like(self._G_far), np.full(len(self.pairs), np.inf)
            # -n^T (J_p - (1 - s) J_a - s J_b)
            G[i] = (1.0 - s) * (n @ state.jacobian(a)[:3]) + s * (n @ state.jacobian(b)[:3]) - n @ state.jacobian(sf)[:3]
            h[i] = self.gain / dt * d if d > 0.0 else 0.0
        if G is None:
            return self._G_far, self._h_far
        return G, h

    def row_names(self, n_rows: int) -> list[str]:
        return list(self._names)
