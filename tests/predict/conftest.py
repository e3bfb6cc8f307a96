"""Synthetic (simulator-free) histories and a tiny predictor for the learned-predictor tests."""

import numpy as np
import pytest

from dynamoma.kinematics.rotations import make_transform, matrix_to_pose9, rot_z, so3_exp
from dynamoma.predict.interface import History


def synthetic_sample(rng, H=12, hdt=0.04, T=8, dt=0.1, n_cand=5):
    """A moving object (constant velocity + slow spin), a camera looking at it, the grasp
    attached to the object; returns (History, world target T x 9)."""
    v = rng.uniform(-0.4, 0.4, 3) * np.array([1, 1, 0.2])
    w = rng.uniform(-0.3, 0.3, 3)
    p0 = np.array([rng.uniform(0.8, 1.5), rng.uniform(-0.5, 0.5), rng.uniform(0.5, 1.0)])
    R0 = so3_exp(rng.normal(size=3))
    G_obj = make_transform(so3_exp(rng.normal(size=3)), rng.uniform(-0.05, 0.05, 3))

    def C(t):
        return make_transform(so3_exp(w * t) @ R0, p0 + v * t)

    times = np.arange(H) * hdt
    t_now = times[-1]
    cam_yaw = rng.uniform(-0.5, 0.5)
    cams, objs, grasps = [], [], []
    for t in times:
        cam_R = rot_z(cam_yaw) @ np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # optical z forward (+x)
        cams.append(make_transform(cam_R, np.array([0.1 * t, 0.0, 1.0])))
        objs.append(C(t))
        grasps.append(matrix_to_pose9(C(t) @ G_obj))
    cand = np.array([np.r_[matrix_to_pose9(C(t_now) @ G_obj @ make_transform(so3_exp(rng.normal(0, 0.1, 3)), rng.normal(0, 0.01, 3))), rng.uniform(0.3, 1)] for _ in range(n_cand)])
    h = History(times=times, grasps=np.array(grasps), object_poses=np.array(objs), camera_poses=np.array(cams), candidates=cand)
    target = np.array([matrix_to_pose9(C(t_now + dt * j) @ G_obj) for j in range(1, T + 1)])
    return h, target


@pytest.fixture
def synthetic():
    return synthetic_sample


def tiny_core(method="truncated", K=4, seed=0, n=32, d_model=32, layers=1):
    """An untrained tiny core fitted (normaliser, anchors) on n synthetic samples, and the data."""
    import torch

    from dynamoma.predict.anchors import fit_anchors
    from dynamoma.predict.features import FeatureConfig, encode_history, stack_features, world_to_frame
    from dynamoma.predict.train import TrainConfig, build_core
    from dynamoma.predict.normalize import RangeNormalizer

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    fcfg = FeatureConfig()
    samples = [synthetic_sample(rng) for _ in range(n)]
    feats = [encode_history(h, fcfg) for h, _ in samples]
    y = np.array([world_to_frame(t, f.frame) for (_, t), f in zip(samples, feats)], np.float32)
    norm = RangeNormalizer.fit(y)
    yn = norm.normalize(y)
    anchors = fit_anchors(yn, K, seed=seed) if method == "truncated" else None
    cfg = TrainConfig(method=method, num_modes=K, d_model=d_model, n_heads=2, n_layers=layers, ffn_dim=2 * d_model)
    core = build_core(cfg, fcfg, norm, anchors)
    ctx = {k: torch.from_numpy(v) for k, v in stack_features(feats).items()}
    return core, fcfg, samples, ctx, torch.from_numpy(yn)


@pytest.fixture
def tiny():
    return tiny_core
