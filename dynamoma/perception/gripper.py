"""Parallel-jaw gripper geometry and the one grasp check shared by annotation and detection.

Everything here is in the tcp frame of the project: origin midway between the finger
pads, +z = approach (palm -> object), +y = closing direction (the fingers move along
+-y), x = y x z. Lengths in metres.

:func:`evaluate_grasps` is the single implementation of "is this parallel-jaw grasp
antipodal and collision-free": the dense annotations (full mesh samples, true normals) and
the grasp-candidate detector (one partial view, estimated normals) both call it. It works
on points, so it needs no mesh and runs on a real robot's point cloud.

The check, for a candidate tcp pose and a cloud of points with normals:

1. *Closing region*: the points between the fingers, ``|x| <= finger half width``,
   ``z`` in the finger's z-range and ``|y| <= window / 2``. Their extremes along y are the
   two contacts; the grasp is re-centred between them (a parallel gripper closes
   symmetrically about the tcp), its width is their distance and the fingers open to
   ``width + 2 * clearance`` (at most the maximum opening).
2. *Collision*: no point inside either finger box at that opening nor inside the palm
   box, all inflated by ``collision_margin``.
3. *Contacts on the pads*: both contacts have z in the pad range.
4. *Force closure*: the contact normals (mean of the points within ``contact_band`` of
   each extreme) lie within the friction cone of the line joining the contacts, for a
   friction coefficient ``mu <= friction_coef``; the smallest such ``mu`` scores the
   grasp: ``score = 1 - 0.9 * mu / friction_coef`` (1 for a perfectly antipodal grasp,
   0.1 at the friction limit).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "GripperGeometry",
    "GraspCheckConfig",
    "GraspEvaluation",
    "evaluate_grasps",
    "force_closure_mu",
    "mu_to_score",
    "grasp_frames",
    "points_in_gripper",
]


@dataclass(frozen=True)
class GripperGeometry:
    """Boxes of the gripper in the tcp frame (m). Defaults: our parallel-jaw gripper.

    Each finger is a box ``x in finger_x``, ``z in finger_z``, ``finger_thickness`` thick
    outward from its inner face (left finger inner face at ``y = +w/2``, right at
    ``y = -w/2`` for an opening ``w``). The palm is the box ``palm_x x palm_y x palm_z``.
    The contact pads are the finger parts with ``z in pad_z``.
    """

    max_width: float = 0.085
    min_width: float = 0.0
    finger_x: tuple[float, float] = (-0.011, 0.011)
    finger_z: tuple[float, float] = (-0.035, 0.015)
    finger_thickness: float = 0.012
    palm_x: tuple[float, float] = (-0.03, 0.03)
    palm_y: tuple[float, float] = (-0.055, 0.055)
    palm_z: tuple[float, float] = (-0.13, -0.035)
    pad_z: tuple[float, float] = (-0.025, 0.015)

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_width < self.max_width):
            raise ValueError(f"need 0 <= min_width < max_width, got {self.min_width}, {self.max_width}")
        if self.finger_thickness <= 0:
            raise ValueError("finger_thickness must be positive")
        for name in ("finger_x", "finger_z", "palm_x", "palm_y", "palm_z", "pad_z"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} must be (low, high) with low < high, got {(lo, hi)}")
        if not (self.finger_z[0] <= self.pad_z[0] and self.pad_z[1] <= self.finger_z[1]):
            raise ValueError("pad_z must lie inside finger_z")

    def boxes(self, width: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Axis-aligned boxes ``{name: (low corner, high corner)}`` at opening ``width``."""
        w = float(width)
        t = self.finger_thickness
        fx, fz = self.finger_x, self.finger_z
        return {
            "left_finger": (np.array([fx[0], w / 2, fz[0]]), np.array([fx[1], w / 2 + t, fz[1]])),
            "right_finger": (np.array([fx[0], -w / 2 - t, fz[0]]), np.array([fx[1], -w / 2, fz[1]])),
            "palm": (
                np.array([self.palm_x[0], self.palm_y[0], self.palm_z[0]]),
                np.array([self.palm_x[1], self.palm_y[1], self.palm_z[1]]),
            ),
        }

    def bounding_radius(self, width: float | None = None) -> float:
        """Radius of the ball about the tcp that holds the whole gripper at ``width``."""
        w = self.max_width if width is None else float(width)
        corners = np.concatenate([np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(-1, 3)
                                  for lo, hi in self.boxes(w).values()])
        return float(np.linalg.norm(corners, axis=1).max())

    def finger_radius(self, width: float | None = None) -> float:
        """Radius of the ball about the tcp that holds both fingers at ``width``."""
        w = self.max_width if width is None else float(width)
        y = w / 2 + self.finger_thickness
        x = max(abs(self.finger_x[0]), abs(self.finger_x[1]))
        z = max(abs(self.finger_z[0]), abs(self.finger_z[1]))
        return float(np.sqrt(x * x + y * y + z * z))


@dataclass(frozen=True)
class GraspCheckConfig:
    """Tolerances of :func:`evaluate_grasps` (lengths in m).

    * ``friction_coef``: largest friction coefficient accepted for force closure (0.5 is
      a rubber-pad-on-plastic value; graspnetAPI sweeps 0.2 .. 1.2).
    * ``clearance``: each finger opens this much beyond its contact before closing.
    * ``collision_margin``: the gripper boxes are inflated by this for collision tests
      (and so for surface samples this far apart a penetration is still caught).
    * ``contact_band``: points within this of an extreme along y form the contact patch
      whose mean normal is tested.
    * ``min_closing_points``: fewer object points between the fingers is an empty grasp.
    * ``recenter_tolerance``: after re-centring, no point may enter the closing region
      farther out than the contacts by more than this.
    """

    friction_coef: float = 0.5
    clearance: float = 0.005
    collision_margin: float = 0.002
    contact_band: float = 0.003
    min_closing_points: int = 3
    recenter_tolerance: float = 0.001

    def __post_init__(self) -> None:
        if self.friction_coef <= 0:
            raise ValueError("friction_coef must be positive")
        if self.clearance < 0 or self.collision_margin < 0 or self.contact_band <= 0:
            raise ValueError("clearance and collision_margin must be >= 0, contact_band > 0")
        if self.collision_margin >= self.clearance + 1e-12 and self.clearance > 0:
            # Fingers inflated past their contacts would "collide" with the contact itself.
            raise ValueError("collision_margin must be smaller than clearance")


def force_closure_mu(p_left: np.ndarray, n_left: np.ndarray, p_right: np.ndarray, n_right: np.ndarray) -> np.ndarray:
    """Smallest friction coefficient for which two contacts are in force closure.

    ``p_*`` contact points, ``n_*`` outward unit surface normals (..., 3). A two-finger
    grasp closes (Nguyen 1988) when the line joining the contacts lies inside both friction
    cones: the angle between ``n_left`` and ``p_left - p_right`` and between ``n_right``
    and ``p_right - p_left`` at most ``atan(mu)``. Returns ``tan(max angle)``, ``inf``
    when an angle reaches 90 degrees or the contacts coincide.
    """
    d = np.asarray(p_left, float) - np.asarray(p_right, float)
    nd = np.linalg.norm(d, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / nd
        cl = np.sum(np.asarray(n_left, float) * d, axis=-1)
        cr = -np.sum(np.asarray(n_right, float) * d, axis=-1)
        c = np.minimum(cl, cr)
        ok = (nd[..., 0] > 1e-9) & np.isfinite(c) & (c > 1e-9)
        c = np.clip(np.where(ok, c, 1.0), -1.0, 1.0)
        mu = np.sqrt(np.maximum(1.0 - c * c, 0.0)) / c
    return np.where(ok, mu, np.inf)


def mu_to_score(mu: np.ndarray, friction_coef: float) -> np.ndarray:
    """Grasp score from the force-closure ``mu``: 1 at mu = 0, 0.1 at ``friction_coef``."""
    return np.clip(1.0 - 0.9 * np.asarray(mu, float) / friction_coef, 0.0, 1.0)


def grasp_frames(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) with z = ``approach`` and y = ``closing`` made orthogonal.

    The closing axis is projected onto the plane normal to the approach; ``x = y x z``.
    Raises ``ValueError`` if they are parallel.
    """
    z = np.asarray(approach, float).reshape(-1, 3)
    y = np.asarray(closing, float).reshape(-1, 3)
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    y = y - np.sum(y * z, axis=1, keepdims=True) * z
    ny = np.linalg.norm(y, axis=1, keepdims=True)
    if np.any(ny < 1e-9):
        raise ValueError("approach and closing directions are parallel")
    y = y / ny
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _local_coords(points: np.ndarray, R: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coordinates (C, M) of ``points`` (M, 3) in each candidate frame (R (C,3,3), c (C,3)).

    float32 (a third of the float64 time here): the problem is first shifted to the
    points' centroid in float64, so the rounding is ~1e-8 m at object scale.
    """
    o = points.mean(0) if len(points) else np.zeros(3)
    Pt = np.ascontiguousarray((points - o).T, dtype=np.float32)
    co = c - o
    out = []
    for j in range(3):
        axis = R[:, :, j]  # (C, 3)
        a32 = np.ascontiguousarray(axis, dtype=np.float32)
        v = a32 @ Pt
        v -= np.sum(axis * co, axis=1).astype(np.float32)[:, None]
        out.append(v)
    return out[0], out[1], out[2]


#: Larger than any coordinate (m) of a point in a candidate frame (float32).
_FAR = np.float32(1e30)


def _in_range(V: np.ndarray, rng: tuple[float, float], margin: float) -> np.ndarray:
    """``rng[0] - margin <= V <= rng[1] + margin`` with one comparison (|V - mid| <= half)."""
    mid = np.float32(0.5 * (rng[0] + rng[1]))
    half = np.float32(0.5 * (rng[1] - rng[0]) + margin)
    if mid == 0:
        return np.abs(V) <= half
    return np.abs(V - mid) <= half


def points_in_gripper(points: np.ndarray, T: np.ndarray, width: float, geometry: GripperGeometry | None = None,
                      margin: float = 0.0) -> np.ndarray:
    """Boolean (M,): which ``points`` (world frame) lie inside the gripper at pose ``T``.

    A plain reference implementation (one pose), used to cross-check :func:`evaluate_grasps`.
    """
    g = geometry or GripperGeometry()
    p = np.asarray(points, float).reshape(-1, 3)
    T = np.asarray(T, float)
    local = (p - T[:3, 3]) @ T[:3, :3]
    inside = np.zeros(len(p), bool)
    for lo, hi in g.boxes(width).values():
        inside |= np.all((local >= lo - margin) & (local <= hi + margin), axis=1)
    return inside


def _patch_normal(mask: np.ndarray, ny: np.ndarray, N: np.ndarray,
                  weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean normal (C, 3) of each contact patch and its confidence (C,).

    ``mask`` (C, M) selects the patch points, ``ny`` (C, M) = n . y of every point, whose
    sign aligns each normal with +y before averaging. Normals are weighted by how much they
    face the finger (``|n . y|``): a flat pad pressing on an edge or a rim is pushed back
    along the faces that touch it, not along the faces that only graze it. ``weights``
    (M,) further weight each point (e.g. the planarity of an estimated normal, low at
    edges); the confidence is the patch's mean weight (1 without weights). A patch whose
    normals are all orthogonal to y gets their plain mean (orthogonal to y, so it fails the
    friction test), or a zero vector.
    """
    wm = ny * mask  # = np.where(mask, ny, 0), without the slow masked select
    if weights is not None:
        wm = wm * weights[None, :]
    out = wm @ N  # = sum of w |n . y| * (sign-aligned n)
    cnt = np.maximum(mask.sum(1), 1)
    nrm = np.linalg.norm(out, axis=1)
    weak = nrm <= 1e-6 * cnt
    if weak.any():
        out[weak] = mask[weak].astype(float) @ N
        nrm = np.linalg.norm(out, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = np.where((nrm > 1e-9 * cnt)[:, None], out / nrm[:, None], 0.0)
    conf = np.ones(len(mask)) if weights is None else (mask.astype(float) @ weights) / cnt
    return normal, conf


@dataclass
class GraspEvaluation:
    """Result of :func:`evaluate_grasps` for ``C`` candidates (input frame of the points).

    ``transforms`` are the re-centred tcp poses; ``widths`` the contact distances,
    ``open_widths`` the openings used for the collision test; ``contact_points`` and
    ``contact_normals`` are (C, 2, 3) for the left (+y) and right (-y) finger, normals
    outward and sign-aligned with their finger; ``mu`` the force-closure coefficient;
    ``geometric_ok`` the closing-region, width, re-centring and pad checks (each one in
    ``checks``, a dict name -> (C,) bool, for diagnostics); ``contact_confidence`` (C, 2)
    the mean ``normal_weights`` of each contact patch; ``collision``
    the gripper-vs-points test; ``valid`` everything including friction; ``scores`` in
    [0, 1] (0 for invalid).
    """

    transforms: np.ndarray
    widths: np.ndarray
    open_widths: np.ndarray
    n_closing: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    mu: np.ndarray
    geometric_ok: np.ndarray
    collision: np.ndarray
    valid: np.ndarray
    scores: np.ndarray
    friction_coef: float = field(default=0.5)
    checks: dict = field(default_factory=dict)
    contact_confidence: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.transforms.shape[0])

    def with_contact_normals(self, normals: np.ndarray) -> "GraspEvaluation":
        """The same evaluation with other contact normals (C, 2, 3): mu, valid, scores redone."""
        n = np.asarray(normals, float)
        mu = force_closure_mu(self.contact_points[:, 0], n[:, 0], self.contact_points[:, 1], n[:, 1])
        valid = self.geometric_ok & ~self.collision & (mu <= self.friction_coef)
        scores = np.where(valid, mu_to_score(np.where(np.isfinite(mu), mu, 0.0), self.friction_coef), 0.0)
        return replace(self, contact_normals=n, mu=mu, valid=valid, scores=scores)


def evaluate_grasps(
    rotations: np.ndarray,
    centers: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    windows: np.ndarray | float | None = None,
    palm_points: np.ndarray | None = None,
    normal_weights: np.ndarray | None = None,
    geometry: GripperGeometry | None = None,
    config: GraspCheckConfig | None = None,
) -> GraspEvaluation:
    """Check ``C`` candidate grasps against a point cloud (see the module docstring).

    Parameters
    ----------
    rotations, centers:
        (C, 3, 3) and (C, 3): candidate tcp poses, in the frame of ``points``.
    points, normals:
        (M, 3) surface points (m) and their unit normals (sign free: contact normals are
        sign-aligned with their finger). Used for the closing region, the contacts and the
        finger collision test.
    windows:
        (C,) or scalar: width (m) of the closing region searched for contacts before
        re-centring; default and upper bound: ``geometry.max_width``.
    palm_points:
        (P, 3) points for the palm collision test; default ``points`` (a coarser cloud is
        enough for the large palm and much cheaper).
    normal_weights:
        (M,) confidence of each normal in the contact-normal average (default all 1).

    Candidates failing a cheap check are dropped before the next, more expensive one, so
    the cost is dominated by the (C, M) coordinate transform.
    """
    g = geometry or GripperGeometry()
    cfg = config or GraspCheckConfig()
    R = np.asarray(rotations, float).reshape(-1, 3, 3)
    c = np.asarray(centers, float).reshape(-1, 3)
    P = np.asarray(points, float).reshape(-1, 3)
    N = np.asarray(normals, float).reshape(-1, 3)
    if R.shape[0] != c.shape[0]:
        raise ValueError(f"{R.shape[0]} rotations but {c.shape[0]} centers")
    if P.shape != N.shape:
        raise ValueError(f"points {P.shape} and normals {N.shape} differ in shape")
    C = R.shape[0]
    win = np.full(C, g.max_width) if windows is None else np.minimum(
        np.broadcast_to(np.asarray(windows, float), (C,)), g.max_width)
    m, t = cfg.collision_margin, g.finger_thickness

    # Outputs (filled for the candidates that get far enough).
    T = np.zeros((C, 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = c
    T[:, 3, 3] = 1.0
    width = np.zeros(C)
    open_w = np.zeros(C)
    n_closing = np.zeros(C, int)
    cpts = np.repeat(c[:, None, :], 2, axis=1)
    cnrm = np.zeros((C, 2, 3))
    collision = np.ones(C, bool)
    contact_conf = np.zeros((C, 2))
    names = ("closing_points", "width", "recenter", "contacts", "pads")
    checks = {k: np.zeros(C, bool) for k in names}
    ev_args = dict(friction_coef=cfg.friction_coef, checks=checks, contact_confidence=contact_conf)

    def result() -> GraspEvaluation:
        ok = np.logical_and.reduce([checks[k] for k in names])
        ev = GraspEvaluation(T, width, open_w, n_closing, cpts, cnrm, np.full(C, np.inf), ok, collision,
                             np.zeros(C, bool), np.zeros(C), **ev_args)
        return ev.with_contact_normals(cnrm)

    if C == 0 or len(P) == 0:
        return result()

    # 1. closing region and contacts inside the search window; re-centre between them.
    X, Y, Z = _local_coords(P, R, c)  # (C, M) each
    slab = _in_range(X, g.finger_x, m) & _in_range(Z, g.finger_z, m)
    inwin = slab & (np.abs(Y) <= (win[:, None] / 2).astype(np.float32))
    n1 = inwin.sum(1)
    # Masked extremes by arithmetic: a select with a scattered boolean mask (np.where) is
    # ten times slower here. Outside the mask the values drop below any coordinate.
    off = (~inwin) * _FAR
    ymax = (Y - off).max(1)
    ymin = (Y + off).min(1)
    has = n1 > 0
    ymax, ymin = np.where(has, ymax, 0.0), np.where(has, ymin, 0.0)
    w = (ymax - ymin).astype(float)
    shift = (0.5 * (ymax + ymin)).astype(float)
    n_closing[:] = n1
    width[:] = w
    open_w[:] = np.minimum(w + 2 * cfg.clearance, g.max_width)
    T[:, :3, 3] = c + R[:, :, 1] * shift[:, None]
    cpts[:] = T[:, None, :3, 3]
    checks["closing_points"][:] = n1 >= cfg.min_closing_points
    checks["width"][:] = has & (w + 2 * cfg.clearance <= g.max_width + 1e-12) & (w >= g.min_width)

    idx = np.nonzero(checks["closing_points"] & checks["width"])[0]
    if len(idx) == 0:
        return result()
    X, Z, slab = X[idx], Z[idx], slab[idx]
    Y = Y[idx] - shift[idx, None]
    half_open = open_w[idx, None] / 2
    absY = np.abs(Y)

    # The closing region at the final opening must not reach beyond the contacts.
    inner = slab & (absY < half_open - m)
    lim = (width[idx] / 2 + cfg.recenter_tolerance)[:, None]
    checks["recenter"][idx] = ~np.any(inner & (absY > lim), axis=1)

    # 2. finger collision at the opening (inflated boxes).
    fingers = np.any(slab & (absY >= half_open - m) & (absY <= half_open + t + m), axis=1)
    collision[idx] = fingers
    keep = checks["recenter"][idx] & ~fingers
    idx, X, Y, Z, inner = idx[keep], X[keep], Y[keep], Z[keep], inner[keep]
    if len(idx) == 0:
        return result()

    # 3. palm collision.
    Ri, ci = R[idx], T[idx, :3, 3]
    if palm_points is None:
        PX, PY, PZ = X, Y, Z
    else:
        PP = np.asarray(palm_points, float).reshape(-1, 3)
        PX, PY, PZ = _local_coords(PP, Ri, ci) if len(PP) else (np.zeros((len(idx), 0)),) * 3
    palm = np.any(_in_range(PZ, g.palm_z, m) & _in_range(PX, g.palm_x, m) & _in_range(PY, g.palm_y, m), axis=1)
    collision[idx] = palm

    # 4. contact patches: points within the band of each extreme; mean point and normal.
    band = cfg.contact_band
    hw = (width[idx] / 2)[:, None]
    left = inner & (Y >= hw - band)
    right = inner & (Y <= -hw + band)
    ny = Ri[:, :, 1] @ N.T
    nl, nr = left.sum(1), right.sum(1)
    checks["contacts"][idx] = (nl > 0) & (nr > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pl = (left @ P) / nl[:, None]
        pr = (right @ P) / nr[:, None]
    wts = None if normal_weights is None else np.asarray(normal_weights, float).reshape(-1)
    Nl, conf_l = _patch_normal(left, ny, N, wts)
    Nr, conf_r = _patch_normal(right, ny, N, wts)
    Nr = -Nr
    contact_conf[idx] = np.stack([conf_l, conf_r], axis=1)
    cpts[idx, 0] = np.where(np.isfinite(pl), pl, ci)
    cpts[idx, 1] = np.where(np.isfinite(pr), pr, ci)
    cnrm[idx, 0] = np.where(np.isfinite(Nl), Nl, 0.0)
    cnrm[idx, 1] = np.where(np.isfinite(Nr), Nr, 0.0)

    # Pads: both contacts' z in the pad range.
    z = np.einsum("ckj,cj->ck", cpts[idx] - ci[:, None, :], Ri[:, :, 2])
    checks["pads"][idx] = np.all((z >= g.pad_z[0]) & (z <= g.pad_z[1]), axis=1)
    return result()
