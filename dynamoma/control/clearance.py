"""Self-clearance rows of the whole-body QP: parts of the robot that its joint limits do
not keep apart (a wrist camera against the forearm, a wrist folded onto the forearm, the
gripper against the upper arm or the base's deck) stay apart.

The parts are simple shapes named in the robot's description
(:class:`dynamoma.kinematics.robot.SelfClearanceModel`): spheres about frame origins,
capsules about the segment between two frame origins, and boxes about a frame's origin.
For a sphere (centre ``p``, radius ``r_s``) and a capsule (segment ``a b``, radius
``r_c``), with ``c`` the segment's point nearest ``p`` and ``n`` the unit vector from
``c`` to ``p``, the clearance is ``d = |p - c| - r_s - r_c - margin`` and its rate
``n^T (J_p - J_c) u``, where ``J_c = (1 - s) J_a + s J_b`` for ``c = a + s (b - a)``
(exact: the velocity of a point of a rigid body is affine in the point). A box is a
capsule of zero length and radius at its point ``c`` nearest ``p`` (the rate is the same
while ``c`` slides on a face: the distance is stationary in ``c``). The row is

    -n^T (J_p - J_c) u <= gain * max(d, 0) / dt,

the same form as the floor rows (:class:`~dynamoma.control.limits.FloorClearance`): in one
step the pair closes at most the fraction ``gain`` of its clearance, a pair at or inside
the margin may not close further, and ``u = 0`` always satisfies the row. The clearances
of all pairs are computed together (one vectorised pass over the frames' positions);
pairs farther apart than ``activation`` are left out (row 0, ``h = inf``): such a row
could bind only at a closing speed above ``gain * activation / dt`` (1.25 m/s with the
defaults), beyond what the wrist joints produce (3.2 rad/s at a lever of at most about
0.25 m). On a solver failure the rows are made soft with the floor rows
(``StepInfo.relaxed`` "floor").

Only the sphere's Jacobian is needed. A joint that moves the sphere and both segment ends
moves them as one rigid body, which changes no distance (``n`` is along ``p - c``): its
column is 0. A joint that moves the sphere and not one end contributes, at that end, the
velocity of a point on the joint's rigid body, ``v_p + w x (x - p)`` from the sphere's own
column ``(v_p, w)``; the robot's description must hang the capsule (the box) upstream of
the sphere (every joint that moves an end moves the sphere), which is checked.
"""

from __future__ import annotations

import math

import numpy as np

from dynamoma.control.limits import RowLimit

__all__ = ["SelfClearance"]


class SelfClearance(RowLimit):
    """One linearised row per (sphere, capsule or box) pair of ``robot.clearance`` (module
    doc). The clearances of all pairs are computed together; the rows only for the pairs
    within ``activation``."""

    name = "clearance"

    def __init__(self, robot, margin: float = 0.0, gain: float = 0.5, activation: float = 0.05) -> None:
        model = robot.clearance
        if not model.spheres or not (model.capsules or model.boxes):
            raise ValueError("SelfClearance needs at least one sphere and one capsule or box in robot.clearance")
        # The frame names were checked by the robot model (RobotModel refuses unknown ones);
        # margin, gain and activation are checked here too: SelfClearance may be built
        # without a ClearanceConfig.
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"SelfClearance gain must be in (0, 1], got {gain!r}")
        for what, val in (("margin", margin), ("activation", activation)):
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"SelfClearance {what} must be finite and >= 0, got {val!r}")
        self.margin, self.gain, self.activation = float(margin), float(gain), float(activation)
        # Capsule pairs first, then box pairs (the rows' order; row_names says which is which).
        pairs = sorted(model.pair_list(), key=lambda pair: len(pair[1]) != 4)
        moves = _moving_columns(robot)
        frames: list[str] = []

        def slot(f: str) -> int:
            if f not in frames:
                frames.append(f)
            return frames.index(f)

        # Per pair: the sphere's frame and the capsule's ends (a box: its frame twice).
        self.pairs, gather, radii, groups = [], [[], [], []], [], {}
        for i, (sph, other) in enumerate(pairs):
            sf, rs, sname = sph
            if len(other) == 4:  # capsule (frame_a, frame_b, radius, name)
                a, b, rc, oname = other
                radii.append(rs + rc)
            else:  # box (frame, half sizes, name): its point nearest the sphere is both ends
                a, half, oname = other
                b = a
                rows, spheres = groups.setdefault((a, half), ([], []))
                rows.append(i)
                spheres.append(slot(sf))
                radii.append(rs)
            for k, f in enumerate((sf, a, b)):
                gather[k].append(slot(f))
            self.pairs.append((sf, a, b, sname, oname))
        self._frames = tuple(frames)
        self._gather = np.array(gather[0] + gather[1] + gather[2], dtype=np.int64)
        # Box pairs grouped by box: (frame, half sizes, pair rows, sphere slots).
        self._box = [(a, np.array(half), np.array(rows), np.array(sl)) for (a, half), (rows, sl) in groups.items()]
        self._radius = np.array(radii) + self.margin
        # Per pair: the u-columns that change its distance, with whether they move each end.
        self._columns = []
        for sf, a, b, _, _ in self.pairs:
            mp, ma, mb = moves(sf), moves(a), moves(b)
            if np.any((ma | mb) & ~mp):
                what = f"capsule {a}-{b}" if a != b else f"box at {a}"
                raise ValueError(f"self clearance: the {what} must hang upstream of the sphere at {sf} "
                                 "(a joint moves it and not the sphere)")
            cols = np.flatnonzero(mp & ~(ma & mb))
            # A slice where the columns are contiguous (the usual case: the joints below
            # the capsule): indexing with it costs a fraction of a fancy index.
            contiguous = len(cols) > 0 and bool(np.all(np.diff(cols) == 1))
            sel = slice(int(cols[0]), int(cols[-1]) + 1) if contiguous else cols
            self._columns.append((sel, ma[cols].tolist(), mb[cols].tolist()))
        self.n_rows = len(self.pairs)
        self._names = [f"{self.name}:{sn}:{on}" for _, _, _, sn, on in self.pairs]

    def clearances(self, state) -> np.ndarray:
        """Each pair's clearance ``d`` (m, beyond the margin; negative inside it)."""
        return self._geometry(state)[0]

    def _geometry(self, state):
        """``(d, s, P, A, B, dist)`` of every pair: clearance, the nearest point's place
        ``s`` on the segment ``A B`` (a box: ``A = B``, its point nearest the sphere), the
        sphere's centre ``P`` (``P``, ``A``, ``B``: 3 x n, world) and the centre's distance
        to the nearest point."""
        X = state.translations(self._frames)
        n = self.n_rows
        Y = X.T[:, self._gather]  # 3 x 3n: sphere centres, then the ends a, then the ends b
        for frame, half, rows, spheres in self._box:
            T = state.pose(frame)
            R, o = T[:3, :3], T[:3, 3]
            c = (np.clip((X[spheres] - o) @ R, -half, half) @ R.T + o).T  # the box's points nearest the centres
            Y[:, n + rows] = c
            Y[:, 2 * n + rows] = c
        P, A = Y[:, :n], Y[:, n:2 * n]
        u, w = Y[:, 2 * n:] - A, P - A
        L2 = (u * u).sum(axis=0)
        s = (w * u).sum(axis=0) / np.where(L2 > 0.0, L2, 1.0)
        np.clip(s, 0.0, 1.0, out=s)
        w -= s * u
        dist = np.sqrt((w * w).sum(axis=0))
        return dist - self._radius, s, P, A, Y[:, 2 * n:], dist

    def fill_inequalities(self, G, h, state, dt, previous):
        d, s_all, P_all, A_all, B_all, dist = self._geometry(state)
        # Pairs far apart get no row; a sphere's centre on the segment (or inside the box)
        # gives no direction to keep them apart along.
        near = np.flatnonzero((d <= self.activation) & (dist >= 1e-9))
        for i in near.tolist():
            cols, ma, mb = self._columns[i]
            px, py, pz = P_all[:, i].tolist()
            Ax, Ay, Az = A_all[:, i].tolist()
            Bx, By, Bz = B_all[:, i].tolist()
            s = float(s_all[i])
            fa, fb = 1.0 - s, s
            cx, cy, cz = Ax + s * (Bx - Ax), Ay + s * (By - Ay), Az + s * (Bz - Az)
            inv = 1.0 / float(dist[i])
            nx, ny, nz = (px - cx) * inv, (py - cy) * inv, (pz - cz) * inv
            move_a, move_b = fa != 0.0, fb != 0.0  # an end with no share in c adds nothing
            ax, ay, az = Ax - px, Ay - py, Az - pz
            bx, by, bz = Bx - px, By - py, Bz - pz
            vals = []
            for (vx, vy, vz, wx, wy, wz), on_a, on_b in zip(state.jacobian(self.pairs[i][0])[:, cols].T.tolist(),
                                                            ma, mb):
                # Relative velocity of the sphere's centre and the segment's point c:
                # v_p - (1 - s) v_a - s v_b, where an end this joint moves has the velocity
                # v_p + w x (x - p) and one it does not move has none.
                rx, ry, rz = vx, vy, vz
                if on_a and move_a:
                    rx -= fa * (vx + wy * az - wz * ay)
                    ry -= fa * (vy + wz * ax - wx * az)
                    rz -= fa * (vz + wx * ay - wy * ax)
                if on_b and move_b:
                    rx -= fb * (vx + wy * bz - wz * by)
                    ry -= fb * (vy + wz * bx - wx * bz)
                    rz -= fb * (vz + wx * by - wy * bx)
                vals.append(-(nx * rx + ny * ry + nz * rz))
            G[i, cols] = vals
            di = float(d[i])
            h[i] = self.gain / dt * di if di > 0.0 else 0.0
        return bool(len(near))

    def row_names(self, n_rows: int) -> list[str]:
        return list(self._names)


def _moving_columns(robot):
    """``moves(frame)``: a boolean array over the u-columns ``[v, omega, arm...]``, true
    where the column's joint moves the frame (the base moves every frame)."""
    model = robot.model
    arm = [model.getJointId(j) for j in robot.arm_joints]

    def moves(frame: str) -> np.ndarray:
        j, chain = model.frames[robot.frame_id(frame)].parentJoint, set()
        while j > 0:
            chain.add(j)
            j = model.parents[j]
        return np.array([True, True] + [jid in chain for jid in arm])

    return moves
