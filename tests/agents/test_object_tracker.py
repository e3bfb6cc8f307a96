"""The hand-written agents' object tracker and close rule, on synthetic observations."""

import numpy as np

from dynamoma.agents import CloseRule, ObjectTracker
from dynamoma.kinematics.rotations import make_transform


def _obs(t, p, visible=True):
    return {"time": np.array([t]), "object_visible": np.array([int(visible)]), "object_pose": make_transform(np.eye(3), p)}


def test_tracker_filters_noise_and_carries_the_estimate_through_a_gap():
    rng = np.random.default_rng(0)
    v = np.array([0.3, -0.1, 0.0])
    tracker = ObjectTracker(window=0.5, memory=1.0)
    errors = []
    for k in range(100):  # 2 s at 50 Hz, 5 mm of noise, hidden from 1.4 s on
        t = 0.02 * k
        truth = np.array([1.0, 0.0, 0.8]) + v * t
        est = tracker.update(_obs(t, truth + rng.normal(0, 0.005, 3), visible=t < 1.4))
        if t > 0.6:
            errors.append(np.linalg.norm(est[:3, 3] - truth))
    errors = np.array(errors)
    assert np.median(errors[:40]) < 0.004  # filtered: below the 5 mm (8.7 mm 3-D) noise
    assert errors[-1] < 0.02  # 0.6 s unseen, carried by the fitted velocity (18 cm travelled)
    assert np.allclose(tracker.velocity, v, atol=0.03)
    assert tracker.update(_obs(3.0, np.zeros(3), visible=False)) is None  # lost after `memory` s


def test_close_rule_looks_where_the_grasp_will_be():
    rule = CloseRule(pos_tol=0.02, settle_tol=0.02, close_time=0.15, hold_steps=2)
    T_tcp = make_transform(np.eye(3), np.array([1.0, 0.0, 0.8]))
    g_now = T_tcp.copy()
    v = np.array([0.0, 0.3, 0.0])  # the grasp moves 4.5 cm during the close
    g_then = make_transform(np.eye(3), g_now[:3, 3] + v * 0.15)
    # A tcp at rest on the grasp now would close on empty air: never.
    assert not any(rule.update(T_tcp, np.zeros(3), T_tcp, g_then) for _ in range(5))
    # Moving with it, settled on its target: after hold_steps steps.
    assert [rule.update(T_tcp, v, T_tcp, g_then) for _ in range(2)] == [False, True]
    rule.reset()
    # Not settled on its own target (still catching up): no.
    far = make_transform(np.eye(3), T_tcp[:3, 3] + [0.05, 0.0, 0.0])
    assert not any(rule.update(T_tcp, v, far, g_then) for _ in range(5))
    # No grasp: no, and the count restarts.
    assert not rule.update(T_tcp, v, T_tcp, None)
