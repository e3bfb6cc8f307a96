"""The learned predictors: schedule, anchors, loss, learning, predictor behaviour, checkpoints."""

import dataclasses

import numpy as np
import pytest
import torch

from conftest import synthetic_sample, tiny_core
from dynamoma.kinematics.rotations import make_transform, matrix_to_pose9, pose9_to_matrix, r6_to_matrix, rot_z
from dynamoma.predict.anchors import closest_anchor, fit_anchors
from dynamoma.predict.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint
from dynamoma.predict.core import PredictorCore
from dynamoma.predict.diffusion import DiffusionPredictor, RegressionPredictor, VanillaDiffusionPredictor, load_predictor
from dynamoma.predict.features import FeatureConfig, encode_history, frame_to_world, stack_features, world_to_frame
from dynamoma.predict.interface import History, as_transforms
from dynamoma.predict.losses import closest_anchor_torch, multimode_loss
from dynamoma.predict.normalize import RangeNormalizer
from dynamoma.predict.schedule import NoiseSchedule, scaled_linear_betas


# ------------------------------------------------------------------ schedule
def test_schedule_is_scaled_linear():
    s = NoiseSchedule()
    i = np.arange(1000)
    expected = (np.sqrt(1e-4) + i / 999 * (np.sqrt(0.02) - np.sqrt(1e-4))) ** 2
    np.testing.assert_allclose(s.betas, expected, rtol=1e-12)
    assert s.betas[0] == pytest.approx(1e-4) and s.betas[-1] == pytest.approx(0.02)
    np.testing.assert_allclose(s.alphas_cumprod, np.cumprod(1 - expected), rtol=1e-12)
    assert float(s.alpha_bar(-1)) == 1.0 and float(s.alpha_bar(999)) < 0.01
    with pytest.raises(ValueError):
        s.alpha_bar(1000)
    with pytest.raises(ValueError):
        scaled_linear_betas(10, 0.1, 0.01)


def test_forward_process_at_zero_returns_the_anchor():
    s = NoiseSchedule()
    anchor = torch.randn(20, 8, 9)
    eps = torch.randn(20, 8, 9)
    x0 = s.add_noise(anchor, 0, torch.zeros_like(eps))
    torch.testing.assert_close(x0, anchor, atol=2e-4 * anchor.abs().max().item(), rtol=0)
    # with noise, t = 0 perturbs by sqrt(1 - abar_0) = 0.01 std only; t = -1 is exact
    assert (s.add_noise(anchor, 0, eps) - anchor).std() < 0.015
    torch.testing.assert_close(s.add_noise(anchor, -1, eps), anchor, atol=0, rtol=0)
    # per-sample timesteps broadcast over the modes
    t = torch.tensor([0, 49])
    x = s.add_noise(anchor[None].expand(2, 20, 8, 9), t[:, None], eps[None].expand(2, 20, 8, 9))
    assert (x[1] - anchor).std() > (x[0] - anchor).std() * 3


def test_ddim_step_recovers_the_clean_sample():
    s = NoiseSchedule()
    x0, eps = torch.randn(3, 20, 72), torch.randn(3, 20, 72)
    for t, tp in [(49, 24), (999, 500), (10, 0)]:
        x_t = s.add_noise(x0, t, eps)
        x_prev = s.ddim_step(x_t, x0, t, tp)  # the network returned the clean sample
        torch.testing.assert_close(x_prev, s.add_noise(x0, tp, eps), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(s.ddim_step(s.add_noise(x0, 24, eps), x0, 24, -1), x0, atol=0, rtol=0)
    assert s.ddim_timesteps(49, 2) == [49, 24]
    assert s.ddim_timesteps(999, 10)[0] == 999 and len(s.ddim_timesteps(999, 10)) == 10


class _OracleNet(torch.nn.Module):
    """Returns a fixed clean sample whatever it is given (to test the sampler)."""

    def __init__(self, cfg, x0):
        super().__init__()
        self.cfg, self.x0 = cfg, x0

    def encode_context(self, **ctx):
        return None

    def forward(self, noisy, t, ctx):
        return self.x0.expand_as(noisy), torch.arange(noisy.shape[1], dtype=torch.float32)[None].expand(noisy.shape[0], -1)


@pytest.mark.parametrize("method", ["truncated", "vanilla"])
def test_sampler_returns_the_network_clean_sample(method):
    from dynamoma.predict.core import DiffusionConfig
    from dynamoma.predict.model import ModelConfig

    mcfg = ModelConfig(num_modes=5)
    x0 = torch.randn(1, 5, 8, 9).clamp(-1.5, 1.5)
    core = PredictorCore(_OracleNet(mcfg, x0), DiffusionConfig(method=method), RangeNormalizer.identity((8, 9)),
                         torch.zeros(5, 8, 9))
    out, logits = core.sample({"camera": torch.zeros(2, 1)})
    torch.testing.assert_close(out, x0.expand(2, 5, 8, 9))


# ------------------------------------------------------------------ anchors and loss
def test_anchors_are_seeded_cluster_centres():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(3, 8, 9)) * 3
    counts = [50, 30, 10]
    x = np.concatenate([c + 0.01 * rng.normal(size=(n, 8, 9)) for c, n in zip(centres, counts)])
    a = fit_anchors(x, 3, seed=1)
    np.testing.assert_allclose(a, fit_anchors(x, 3, seed=1))
    np.testing.assert_allclose(a, centres, atol=0.02)  # sorted by cluster size, largest first
    assert (closest_anchor(x, a) == np.repeat([0, 1, 2], counts)).all()
    with pytest.raises(ValueError):
        fit_anchors(x[:2], 3)


def test_loss_uses_the_mode_of_the_closest_anchor():
    anchors = torch.stack([torch.full((8, 9), v) for v in (-1.0, 0.0, 1.0, 2.0)])
    gt = torch.full((1, 8, 9), 0.9)
    pos = closest_anchor_torch(gt, anchors)
    assert pos.tolist() == [2]
    pred = anchors[None].clone()
    pred[0, 2] = gt[0]  # mode 2 is exact, the others are far off
    pred.requires_grad_(True)
    logits = torch.tensor([[0.0, 0.0, 5.0, 0.0]], requires_grad=True)
    loss, parts = multimode_loss(pred, logits, gt, pos, cls_weight=0.0)
    assert parts["l1"] == 0.0 and parts["acc"] == 1.0
    pred2 = anchors[None].clone().requires_grad_(True)
    loss2, _ = multimode_loss(pred2, logits, gt, pos, cls_weight=0.0)
    loss2.backward()
    g = pred2.grad[0].abs().sum(dim=(1, 2))
    assert g[2] > 0 and g[[0, 1, 3]].sum() == 0  # only the positive mode is regressed
    # the classification term pushes the positive logit up and the others down
    logits0 = torch.zeros(1, 4, requires_grad=True)
    multimode_loss(pred.detach(), logits0, gt, pos, cls_weight=1.0)[0].backward()
    assert logits0.grad[0, 2] < 0 and (logits0.grad[0, [0, 1, 3]] > 0).all()


def test_tiny_model_overfits_a_tiny_dataset():
    torch.set_num_threads(1)
    core, fcfg, samples, ctx, yn = tiny_core("truncated", K=4, n=16, d_model=32, layers=1)
    gen = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(core.model.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 400)
    core.model.train()
    first = None
    for step in range(400):
        loss, parts = core.loss(ctx, yn, generator=gen)
        first = parts["l1"] if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    # normalised units (targets span about [-1, 1]); a random-init network starts near 0.35
    assert parts["l1"] < 0.15 * first and parts["l1"] < 0.05 and parts["acc"] == 1.0
    core.model.eval()
    traj, logits = core.sample(ctx, generator=torch.Generator().manual_seed(0))
    sel = traj[torch.arange(16), logits.argmax(1)]
    assert (sel - yn).abs().mean() < 0.1


# ------------------------------------------------------------------ features
def test_features_are_robot_centric_and_round_trip():
    rng = np.random.default_rng(3)
    h, target = synthetic_sample(rng)
    f = encode_history(h, FeatureConfig())
    rel = world_to_frame(target, f.frame)
    np.testing.assert_allclose(frame_to_world(rel, f.frame)[:, :3], target[:, :3], atol=1e-9)
    np.testing.assert_allclose(
        np.einsum("tij,tij->t", r6_to_matrix(frame_to_world(rel, f.frame)[:, 3:]), r6_to_matrix(target[:, 3:])), 3.0, atol=1e-9
    )
    # moving the whole scene (yaw + translation) changes nothing in the frame
    W = make_transform(rot_z(1.1), np.array([3.0, -2.0, 0.0]))
    moved = History(
        times=h.times, grasps=matrix_to_pose9(W @ pose9_to_matrix(h.grasps)), object_poses=W @ h.object_poses,
        camera_poses=W @ h.camera_poses,
        candidates=np.c_[matrix_to_pose9(W @ pose9_to_matrix(h.candidates[:, :9])), h.candidates[:, 9]],
    )
    g = encode_history(moved, FeatureConfig())
    for a, b in [(f.camera, g.camera), (f.obj, g.obj), (f.candidates, g.candidates)]:
        np.testing.assert_allclose(a, b, atol=1e-5)
    np.testing.assert_allclose(world_to_frame(matrix_to_pose9(W @ pose9_to_matrix(target)), g.frame), rel, atol=1e-9)


def test_object_cv_prior_is_exact_for_a_constant_twist():
    rng = np.random.default_rng(5)
    h, target = synthetic_sample(rng)  # the object moves with a constant twist
    cfg = FeatureConfig(prior="object_cv", prior_window=0.3)
    f = encode_history(h, cfg)
    rel = world_to_frame(target, f.frame)
    assert np.abs(f.frame.prior).max() > 0.01  # the object does move
    np.testing.assert_allclose(rel[:, :3], 0.0, atol=1e-8)  # nothing left for the network
    np.testing.assert_allclose(frame_to_world(rel, f.frame)[:, :3], target[:, :3], atol=1e-9)
    # the same features as without the prior; only the target representation changes
    plain = encode_history(h, FeatureConfig())
    np.testing.assert_allclose(plain.obj, f.obj)
    np.testing.assert_allclose(plain.camera, f.camera)
    # a single history sample: no motion to fit, the prior is zero
    one = History(times=h.times[-1:], grasps=h.grasps[-1:], object_poses=h.object_poses[-1:],
                  camera_poses=h.camera_poses[-1:])
    assert np.all(encode_history(one, cfg).frame.prior == 0.0)
    with pytest.raises(ValueError, match="prior"):
        FeatureConfig(prior="quadratic")
    # object_velocity: the centre's fitted velocity alone (the spin left out), in F.
    fv = encode_history(h, FeatureConfig(prior="object_velocity", prior_window=0.3))
    o = as_transforms(h.object_poses)
    v = (o[-1, :3, 3] - o[0, :3, 3]) / (h.times[-1] - h.times[0])
    np.testing.assert_allclose(fv.frame.prior, (v * 0.1 * np.arange(1, 9)[:, None]) @ fv.frame.R, atol=1e-9)
    assert np.abs(fv.frame.prior - f.frame.prior).max() > 1e-4  # the twist's arc is not in it
    # prior_sighted: the same where every row is a sighting; where the newest rows repeat the
    # last sighting (out of view), the velocity it was seen with instead of a stop.
    sighted = FeatureConfig(prior="object_velocity", prior_window=0.3, prior_sighted=True)
    np.testing.assert_array_equal(encode_history(h, sighted).frame.prior, fv.frame.prior)
    o_stale = o.copy()
    o_stale[6:] = o[5]  # the last six rows (0.2 s) copy the sighting at t = 0.2 s
    stale = dataclasses.replace(h, object_poses=o_stale)
    rows = encode_history(stale, FeatureConfig(prior="object_velocity", prior_window=0.1))
    seen = encode_history(stale, dataclasses.replace(sighted, prior_window=0.1))
    np.testing.assert_allclose(rows.frame.prior, 0.0, atol=1e-12)
    np.testing.assert_allclose(seen.frame.prior, fv.frame.prior, atol=1e-6)
    with pytest.raises(ValueError, match=r"\(\.\.\., 8, 9\)"):
        world_to_frame(target[:5], f.frame)


# ------------------------------------------------------------------ predictors
@pytest.fixture(scope="module")
def predictors():
    out = {}
    for cls, method, K in [(DiffusionPredictor, "truncated", 4), (VanillaDiffusionPredictor, "vanilla", 4),
                           (RegressionPredictor, "regression", 1)]:
        core, fcfg, samples, ctx, yn = tiny_core(method, K=K, n=8)
        out[method] = (cls(core, fcfg, seed=0), samples)
    return out


@pytest.mark.parametrize("method", ["truncated", "vanilla", "regression"])
def test_predictions_are_finite_rotations_and_seeded(predictors, method):
    pred, samples = predictors[method]
    h = samples[0][0]
    p = pred.predict(h)
    K = 1 if method == "regression" else 4
    assert p.trajectories.shape == (K, 8, 9) and np.all(np.isfinite(p.trajectories))
    assert p.confidences.shape == (K,) and p.confidences.sum() == pytest.approx(1.0) and 0 <= p.selected < K
    a, b = p.trajectories[..., 3:6], p.trajectories[..., 6:9]
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1, atol=1e-9)
    np.testing.assert_allclose((a * b).sum(-1), 0, atol=1e-9)
    np.testing.assert_array_equal(pred.predict(h).trajectories, p.trajectories)  # same seed, same prediction
    if method != "regression":
        other = type(pred)(pred.core, pred.features, seed=1).predict(h)
        assert not np.allclose(other.trajectories, p.trajectories)


@pytest.mark.parametrize("backend", ["onnxruntime", "torchscript"])
@pytest.mark.parametrize("method", ["truncated", "regression"])
def test_compiled_single_call_matches_the_eager_modules(predictors, method, backend):
    pred, samples = predictors[method]
    compiled = type(pred)(pred.core, pred.features, seed=0, backend=backend)
    eager = type(pred)(pred.core, pred.features, seed=0, backend="eager")
    for h, _ in samples[:3]:
        a, b = compiled.predict(h), eager.predict(h)  # one compiled sampling pass vs the eager modules
        assert compiled._compiled is not False  # the graph was built (no silent fallback)
        np.testing.assert_allclose(a.trajectories, b.trajectories, atol=1e-5)
        np.testing.assert_allclose(a.confidences, b.confidences, atol=1e-5)
        assert a.selected == b.selected
        np.testing.assert_array_equal(compiled.predict(h).trajectories, a.trajectories)  # deterministic


def test_an_unknown_backend_is_refused_and_a_failed_graph_falls_back(predictors, monkeypatch):
    pred, samples = predictors["truncated"]
    with pytest.raises(ValueError, match="unknown predictor backend 'tensorrt'"):
        type(pred)(pred.core, pred.features, backend="tensorrt")
    from dynamoma.predict import runtime

    def broken(*args, **kwargs):
        raise RuntimeError("exporter unavailable")

    monkeypatch.setattr(runtime, "_onnx_session", broken)
    fallback = type(pred)(pred.core, pred.features, seed=0)
    with pytest.warns(RuntimeWarning, match="cannot build the onnxruntime graph.*exporter unavailable"):
        p = fallback.predict(samples[0][0])
    eager = type(pred)(pred.core, pred.features, seed=0, backend="eager").predict(samples[0][0])
    np.testing.assert_array_equal(p.trajectories, eager.trajectories)


def test_short_and_bad_histories(predictors):
    pred, samples = predictors["truncated"]
    h = samples[1][0]
    one = History(times=h.times[-1:], grasps=h.grasps[-1:], object_poses=h.object_poses[-1:], camera_poses=h.camera_poses[-1:])
    assert np.all(np.isfinite(pred.predict(one).trajectories))
    with pytest.raises(ValueError, match="empty"):
        pred.predict(History(times=np.zeros(0), grasps=np.zeros((0, 9)), object_poses=np.zeros((0, 4, 4)), camera_poses=np.zeros((0, 4, 4))))
    with pytest.raises(ValueError, match="camera_poses"):
        pred.predict(History(times=h.times, grasps=h.grasps))
    newest_nan = History(times=h.times, grasps=h.grasps.copy(), object_poses=h.object_poses, camera_poses=h.camera_poses)
    newest_nan.grasps[-1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pred.predict(newest_nan)
    # a NaN in an older frame masks that frame: same as leaving it out
    old_nan = History(times=h.times, grasps=h.grasps.copy(), object_poses=h.object_poses.copy(), camera_poses=h.camera_poses, candidates=h.candidates)
    old_nan.object_poses[3, 0, 3] = np.nan
    keep = np.arange(len(h.times)) != 3
    dropped = History(times=h.times[keep], grasps=h.grasps[keep], object_poses=h.object_poses[keep], camera_poses=h.camera_poses[keep], candidates=h.candidates)
    np.testing.assert_allclose(pred.predict(old_nan).trajectories, pred.predict(dropped).trajectories, atol=1e-6)
    assert not encode_history(old_nan).history_mask[3]


# ------------------------------------------------------------------ checkpoints
def test_checkpoint_round_trip_and_errors(tmp_path, predictors):
    pred, samples = predictors["truncated"]
    path = save_checkpoint(tmp_path / "p.pt", pred.core, pred.features, meta={"seed": 0})
    loaded = load_predictor(path)
    assert isinstance(loaded, DiffusionPredictor) and loaded.meta["seed"] == 0
    h = samples[2][0]
    np.testing.assert_array_equal(loaded.predict(h).trajectories, pred.predict(h).trajectories)
    with pytest.raises(ValueError, match="needs a 'vanilla'"):
        VanillaDiffusionPredictor.load(path)
    # corrupt: truncated file, random bytes
    data = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    for bad in ("trunc.pt", "junk.pt"):
        with pytest.raises(ValueError, match="not a readable"):
            load_checkpoint(tmp_path / bad)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    # mismatched: version, foreign dict, weights of another size, anchors of another shape
    blob = torch.load(path, weights_only=True)
    for change, match in [
        ({"format_version": FORMAT_VERSION + 1}, "format version"),
        ({"format": "something.else"}, "not a dynamoma predictor"),
        ({"model_config": {**blob["model_config"], "d_model": 48}}, "do not match"),
        ({"anchors": torch.zeros(3, 8, 9)}, "anchors"),
        ({"model_config": {**blob["model_config"], "bogus": 1}}, "unknown keys"),
    ]:
        torch.save({**blob, **change}, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match=match):
            load_checkpoint(tmp_path / "bad.pt")


def test_normalizer_round_trip():
    x = np.random.default_rng(0).normal(size=(100, 8, 9)) * 3 + 1
    n = RangeNormalizer.fit(x)
    np.testing.assert_allclose(n.denormalize(n.normalize(x.astype(np.float32))), x, atol=1e-4)
    assert np.percentile(np.abs(n.normalize(x)), 95) <= 1.0
    with pytest.raises(ValueError):
        RangeNormalizer(np.zeros(3), np.zeros(3))


def test_mirror_augmentation_is_the_mirrored_scene():
    """mirror_context / mirror_trajectories equal the features of the scene reflected
    through the vertical plane of the camera heading (y -> -y in F)."""
    from dynamoma.predict.features import mirror_context, mirror_trajectories

    rng = np.random.default_rng(5)
    h, target = synthetic_sample(rng)
    f = encode_history(h, FeatureConfig())
    o, RF = f.frame.origin, f.frame.R
    W = RF @ np.diag([1.0, -1.0, 1.0]) @ RF.T  # the reflection (det -1), through o
    S = np.diag([1.0, -1.0, 1.0])

    def mirror(T):
        T = np.array(T, dtype=float)
        T[..., :3, :3] = W @ T[..., :3, :3] @ S  # proper again: the body y axis negated
        T[..., :3, 3] = o + (T[..., :3, 3] - o) @ W.T
        return T

    m = History(
        times=h.times, grasps=matrix_to_pose9(mirror(pose9_to_matrix(h.grasps))), object_poses=mirror(h.object_poses),
        camera_poses=mirror(h.camera_poses),
        candidates=np.c_[matrix_to_pose9(mirror(pose9_to_matrix(h.candidates[:, :9]))), h.candidates[:, 9]],
    )
    g = encode_history(m, FeatureConfig())
    np.testing.assert_allclose(g.frame.origin, o, atol=1e-9)
    np.testing.assert_allclose(g.frame.R, RF, atol=1e-9)
    fm = mirror_context(stack_features([f]))
    gs = stack_features([g])
    for k in ("camera", "obj", "candidates"):
        np.testing.assert_allclose(fm[k], gs[k], atol=1e-5)
    rel = world_to_frame(target, f.frame)
    rel_m = world_to_frame(matrix_to_pose9(mirror(pose9_to_matrix(target))), g.frame)
    np.testing.assert_allclose(mirror_trajectories(rel), rel_m, atol=1e-6)


def test_focal_loss_and_a_separate_classification_positive():
    pred = torch.zeros(2, 4, 8, 9)
    gt = torch.zeros(2, 8, 9)
    pos = torch.tensor([0, 1])
    cpos = torch.tensor([3, 2])
    for kind in ("bce", "focal"):
        logits = torch.zeros(2, 4, requires_grad=True)
        loss, parts = multimode_loss(pred, logits, gt, pos, cls_positive=cpos, cls_loss=kind)
        loss.backward()
        g = logits.grad
        assert g[0, 3] < 0 and g[1, 2] < 0 and g[0, 0] > 0 and g[1, 1] > 0, kind  # pushes cpos, not pos
    # the focal loss down-weights confident, correct logits
    easy = torch.tensor([[-6.0, -6.0, -6.0, 6.0]])
    hard = torch.tensor([[0.0, 0.0, 0.0, 0.0]])
    f = lambda lg: multimode_loss(pred[:1], lg, gt[:1], pos[:1], cls_positive=cpos[:1], cls_loss="focal")[1]["cls"]
    assert f(easy) < 1e-3 * f(hard)
    with pytest.raises(ValueError):
        multimode_loss(pred, torch.zeros(2, 4), gt, pos, cls_loss="nope")


def test_position_assignment_ignores_the_rotations_and_risk_selection():
    from dynamoma.predict.core import DiffusionConfig
    from dynamoma.predict.model import ModelConfig, TrajectoryDenoiser
    from dynamoma.predict.normalize import RangeNormalizer

    anchors = torch.zeros(2, 8, 9)
    anchors[0, :, 0] = 0.5  # anchor 0: right position, very wrong rotation elements
    anchors[0, :, 3:] = 5.0
    anchors[1, :, 0] = -0.5  # anchor 1: wrong position, exact rotation elements
    gt = torch.zeros(1, 8, 9)
    gt[0, :, 0] = 0.5
    norm = RangeNormalizer.identity((8, 9))
    model = TrajectoryDenoiser(ModelConfig(num_modes=2))
    full = PredictorCore(model, DiffusionConfig(), norm, anchors)
    posi = PredictorCore(model, DiffusionConfig(assign="position"), norm, anchors)
    assert full.assign_positive(gt).tolist() == [1] and posi.assign_positive(gt).tolist() == [0]
    np.testing.assert_allclose(posi.position_error(anchors[None], gt)[0].numpy(), [0.0, 1.0], atol=1e-6)
    # risk selection: two modes agree, a third (slightly more confident) is an outlier
    traj = torch.zeros(1, 3, 8, 9)
    traj[0, 2, :, 0] = 1.0
    logits = torch.tensor([[0.0, 0.0, 0.5]])
    core3 = PredictorCore(TrajectoryDenoiser(ModelConfig(num_modes=3)), DiffusionConfig(method="vanilla"), norm, None)
    assert core3.select(traj, logits, "argmax").tolist() == [2]
    assert core3.select(traj, logits, "risk").tolist() in ([0], [1])
    with pytest.raises(ValueError):
        DiffusionConfig(assign="nope")


def test_the_default_backend_comes_from_the_environment(predictors, monkeypatch):
    pred, _ = predictors["truncated"]
    monkeypatch.delenv("DYNAMOMA_PREDICTOR_BACKEND", raising=False)
    assert type(pred)(pred.core, pred.features).backend == "onnxruntime"
    monkeypatch.setenv("DYNAMOMA_PREDICTOR_BACKEND", "torchscript")
    assert type(pred)(pred.core, pred.features).backend == "torchscript"
    assert type(pred)(pred.core, pred.features, backend="eager").backend == "eager"  # an explicit one wins
    monkeypatch.setenv("DYNAMOMA_PREDICTOR_BACKEND", "gpu")
    with pytest.raises(ValueError, match=r"\$DYNAMOMA_PREDICTOR_BACKEND: unknown predictor backend 'gpu'"):
        type(pred)(pred.core, pred.features)


@pytest.mark.parametrize("name, sighted, keep", [("velocity_prior", False, 0.2), ("sighted_mix", True, 0.4)])
def test_the_committed_candidates_load_and_predict(name, sighted, keep):
    """The candidate checkpoints of models/predictor/candidates (not the default): their
    motion prior is the object's fitted velocity (on the last rows, or on the sightings),
    and they predict 20 finite modes from a history."""
    from pathlib import Path

    path = Path(__file__).parents[2] / f"models/predictor/candidates/{name}/predictor.pt"
    pred = load_predictor(path, backend="eager")
    assert pred.features.prior == "object_velocity" and pred.features.prior_sighted is sighted
    assert pred.keep_ratio == pytest.approx(keep)
    h, _ = synthetic_sample(np.random.default_rng(0))
    p = pred.predict(h)
    assert p.trajectories.shape == (20, 8, 9) and np.isfinite(p.trajectories).all()
    assert p.confidences.sum() == pytest.approx(1.0, abs=1e-5)
