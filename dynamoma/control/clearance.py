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
from typing import NamedTuple

import numpy as np

from dynamoma.control.limits import RowLimit

__all__ = ["SelfClearance"]


class _Near(NamedTuple):
    """What a full pass leaves for the steps after it: the arm's joints then, the near
    pairs' frames and each near pair's index with its points among them, and per far pair
    its clearance beyond the activation distance and its motion bound (``None``: no bound,
    a full pass every step)."""

    q: np.ndarray
    frames: tuple
    pairs: list
    slack: np.ndarray
    bound: np.ndarray | None


class SelfClearance(RowLimit):
    """One linearised row per (sphere, capsule or box) pair of ``robot.clearance`` (module
    doc), written for the pairs within ``activation``. All clearances are computed together
    in a full pass; between full passes only the pairs that were within ``activation +
    near_band`` are evaluated, until the arm has moved enough that a far pair may have
    come within ``activation`` (:func:`_motion_bounds`)."""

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
        self._radii = self._radius.tolist()
        self._halves = [tuple(other[1]) if len(other) == 3 else None for _, other in pairs]
        self._arm = robot.arm_slice
        self._bound, self._cache = _motion_bounds(robot, self.pairs, self._halves), None

    def clearances(self, state) -> np.ndarray:
        """Each pair's clearance ``d`` (m, beyond the margin; negative inside it), all pairs
        in one vectorised pass."""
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
        return np.sqrt((w * w).sum(axis=0)) - self._radius

    #: m: pairs within ``activation`` plus this at a full pass are re-evaluated every step.
    near_band = 0.05

    def fill_inequalities(self, G, h, state, dt, previous):
        # The far pairs are evaluated again only when the arm may have brought one of them
        # within the activation distance: a clearance changes by at most the joints' motion
        # times their lever arms (_motion_bounds), so until then the pairs near at the last
        # full pass are the only candidates. Rows always come from the same per-pair code,
        # whichever path chose the pairs.
        q = state.q[self._arm]
        c = self._cache
        if c is None or c.bound is None or not (c.bound @ np.abs(q - c.q) < c.slack).all():
            d = self.clearances(state)
            near = d <= self.activation + self.near_band
            far = ~near
            frames, pairs = [], []
            for i in np.flatnonzero(near).tolist():
                sf, a, b, _, _ = self.pairs[i]
                ends = (sf,) if self._halves[i] is not None else (sf, a, b)
                for f in ends:
                    if f not in frames:
                        frames.append(f)
                pairs.append((i, *(frames.index(f) for f in ends)))
            self._cache = c = _Near(q.copy(), tuple(frames), pairs, d[far] - self.activation,
                                    self._bound[far] if self._bound is not None else None)
        X = state.translations(c.frames).tolist() if c.frames else []
        wrote = False
        for i, *points in c.pairs:
            wrote |= self._fill_row(G, h, state, dt, i, [X[k] for k in points])
        return wrote

    def _pair(self, state, i: int, points: list):
        """Pair ``i``'s ``(d, s, n, P, A, B)`` (clearance, the nearest point's place on the
        segment, the unit vector from it to the sphere's centre or ``None``, the three
        points), as Python floats (cheaper than numpy for three-vectors). ``points``: the
        positions of the sphere's frame and (a capsule) of the segment's ends."""
        px, py, pz = P = points[0]
        half = self._halves[i]
        if half is None:
            A, B = points[1], points[2]
        else:  # the box's point nearest the centre, in the box's axes and back
            a = self.pairs[i][1]
            T = state.pose(a)
            R = T[:3, :3].tolist()
            o = T[:3, 3].tolist()
            dx, dy, dz = px - o[0], py - o[1], pz - o[2]
            loc = [min(max(R[0][k] * dx + R[1][k] * dy + R[2][k] * dz, -half[k]), half[k]) for k in range(3)]
            A = B = [o[j] + R[j][0] * loc[0] + R[j][1] * loc[1] + R[j][2] * loc[2] for j in range(3)]
        ax, ay, az = A
        ux, uy, uz = B[0] - ax, B[1] - ay, B[2] - az
        L2 = ux * ux + uy * uy + uz * uz
        s = 0.0 if L2 <= 0.0 else min(max(((px - ax) * ux + (py - ay) * uy + (pz - az) * uz) / L2, 0.0), 1.0)
        wx, wy, wz = px - ax - s * ux, py - ay - s * uy, pz - az - s * uz
        dist = math.sqrt(wx * wx + wy * wy + wz * wz)
        n = None if dist < 1e-9 else (wx / dist, wy / dist, wz / dist)
        return dist - self._radii[i], s, n, P, A, B

    def _fill_row(self, G, h, state, dt, i: int, points: list) -> bool:
        """Write pair ``i``'s row if it is within the activation distance; whether it did."""
        d, s, n, P, A, B = self._pair(state, i, points)
        if d > self.activation or n is None:
            return False  # far apart, or no direction to keep them apart along
        cols, ma, mb = self._columns[i]
        nx, ny, nz = n
        px, py, pz = P
        fa, fb = 1.0 - s, s
        move_a, move_b = fa != 0.0, fb != 0.0  # an end with no share in c adds nothing
        ax, ay, az = A[0] - px, A[1] - py, A[2] - pz
        bx, by, bz = B[0] - px, B[1] - py, B[2] - pz
        vals = []
        for (vx, vy, vz, wx, wy, wz), on_a, on_b in zip(state.jacobian(self.pairs[i][0])[:, cols].T.tolist(), ma, mb):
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
        h[i] = self.gain / dt * d if d > 0.0 else 0.0
        return True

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


def _motion_bounds(robot, pairs, halves):
    """``K`` (pairs x arm joints): pair ``i``'s clearance changes by at most
    ``K[i] @ |q_arm' - q_arm|`` between two configurations (m, rad), whatever the base
    does; ``None`` where a shape moves with a joint that is not an arm joint (a finger).

    The clearance is a distance between two rigid sets, so it changes by at most the
    displacements of the two sets, taken in the frame of any link upstream of both (the
    base's motion moves both alike). A joint that moves the sphere and the whole capsule
    (the box) moves them alike too; any other joint ``j`` that moves a point displaces it
    by at most ``|dq_j|`` times the point's distance from the joint's axis, bounded here by
    the lengths of the kinematic chain from joint ``j`` to the point (plus a box's half
    diagonal)."""
    model = robot.model
    arm = [model.getJointId(j) for j in robot.arm_joints]

    def chain(frame: str) -> dict[int, float] | None:
        """For each joint above ``frame``: the chain's length from that joint to the frame."""
        f = model.frames[robot.frame_id(frame)]
        out, length, j = {}, float(np.linalg.norm(f.placement.translation)), f.parentJoint
        while j > 0:
            if j not in arm and model.parents[j] > 0:
                return None  # moved by a joint that is neither the base's nor the arm's
            out[j] = length
            length += float(np.linalg.norm(model.jointPlacements[j].translation))
            j = model.parents[j]
        return out

    K = np.zeros((len(pairs), len(arm)))
    for i, ((sf, a, b, _, _), half) in enumerate(zip(pairs, halves)):
        cs, ca, cb = chain(sf), chain(a), chain(b)
        if cs is None or ca is None or cb is None:
            return None
        extra = float(np.linalg.norm(half)) if half is not None else 0.0
        for k, j in enumerate(arm):
            if j in ca and j in cb:
                continue  # moves the sphere and the whole capsule (box) alike
            K[i, k] = cs.get(j, 0.0) + max(ca.get(j, 0.0), cb.get(j, 0.0)) + (extra if j in ca else 0.0)
    return K
