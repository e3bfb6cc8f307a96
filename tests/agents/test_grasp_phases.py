"""The hand-written agents' final approach and lift, on synthetic observations."""

import numpy as np
import pytest

from dynamoma.agents.model_based import GraspAgent
from dynamoma.control.anticipation import anticipation_target
from dynamoma.kinematics.rotations import make_transform, matrix_to_pose9, pose9_to_matrix

R_GRASP = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)  # approach along +x
V = np.array([0.0, 0.3, 0.0])  # the grasp crosses at 0.3 m/s


def _agent(**kwargs):
    agent = GraspAgent(**kwargs)
    # A perfect constant-velocity prediction of the grasp.
    agent.future = lambda obs, info: np.stack(
        [np.r_[agent._history[-1][1][:3] + V * agent.dt * j, agent._history[-1][1][3:]] for j in range(1, agent.horizon + 1)]
    )
    return agent


def _g(t):
    return matrix_to_pose9(make_transform(R_GRASP, np.array([1.0, 0.0, 0.8]) + V * t))


def test_the_lead_fades_out_so_the_tcp_meets_the_grasp_moving_with_it():
    t = 1.0
    g = _g(t)
    at_grasp = pose9_to_matrix(g)
    agent = _agent()
    target, twist, traj, alpha = agent._track({}, None, g, at_grasp, t)
    assert alpha == 0.0 and np.allclose(target[:3, 3], g[:3], atol=1e-9)  # no lead on the grasp
    assert np.allclose(twist[:3], V)  # it moves with the grasp
    # Without the fade the paper's g* leads by about 0.15 s of motion (4.5 cm here).
    lead, *_ = _agent(lead_fade=False)._track({}, None, g, at_grasp, t)
    assert 0.03 < np.linalg.norm(lead[:3, 3] - g[:3]) < 0.06
    # From d_near out, g* as the paper has it (backed off by alpha x standoff).
    far = make_transform(R_GRASP, g[:3] - np.array([0.3, 0.0, 0.0]))
    target, _, traj, alpha = agent._track({}, None, g, far, t)
    g_star, a = anticipation_target(far[:3, 3], g, traj, agent.anticipation)
    T_star = pose9_to_matrix(g_star)
    assert a == alpha and np.allclose(target[:3, 3], T_star[:3, 3] - alpha * agent.standoff * T_star[:3, 2])


def _obs(t, opening):
    T_obj = make_transform(np.eye(3), np.array([1.0, 0.0, 0.8]))
    return {
        "time": np.array([t]), "q": np.r_[np.zeros(9), opening], "tcp_pose": make_transform(R_GRASP, T_obj[:3, 3]),
        "object_pose": T_obj, "object_position": T_obj[:3, 3], "object_visible": np.array([1]),
        "g_cur": matrix_to_pose9(make_transform(R_GRASP, T_obj[:3, 3])), "g_cur_valid": np.array([1]),
    }


def test_fingers_that_close_on_nothing_during_the_lift_reopen():
    for opening, phase in ((0.03, "lift"), (0.001, "reopen")):
        agent = GraspAgent()
        agent.reset()
        agent.act(_obs(0.0, 0.03))
        agent._set_phase("lift", 0.0)
        agent._lift_target = make_transform(R_GRASP, np.array([1.0, 0.0, 0.95]))
        a = agent.act(_obs(0.02, opening))
        assert agent.phase == phase and a["close"] == (phase == "lift")


def test_a_lift_speed_ramps_the_lift_target_up_from_where_the_grip_was_made():
    start = np.array([1.0, 0.0, 0.8])

    def lift_heights(**kwargs):
        agent = GraspAgent(**kwargs)
        agent.reset()
        agent.act(_obs(0.0, 0.03))
        agent._set_phase("lift", 0.0)
        agent._lift_target = make_transform(R_GRASP, start + [0.0, 0.0, agent.lift_height])
        return [agent.act(_obs(t, 0.03))["tcp_target"][2, 3] - start[2] for t in (0.02, 0.2, 0.4, 1.0)]

    assert np.allclose(lift_heights(), 0.15)  # off: the whole height at once
    assert np.allclose(lift_heights(lift_speed=0.25), [0.005, 0.05, 0.1, 0.15])
    for bad in (-0.1, float("nan"), "fast", True):
        with pytest.raises(ValueError, match="lift_speed"):
            GraspAgent(lift_speed=bad)


def test_the_close_rule_can_be_revised_on_other_inputs():
    from dynamoma.agents.model_based import CloseRule

    rule = CloseRule(hold_steps=2)
    at = make_transform(R_GRASP, [1.0, 0.0, 0.8])
    off = make_transform(R_GRASP, [1.0, 0.05, 0.8])  # 5 cm away: beyond every tolerance
    still = np.zeros(3)
    assert not rule.update(at, still, at, at)  # one step near: not yet
    assert not rule.update(at, still, off, off)  # ... then not near: the count restarts
    assert rule.revise(at, still, at, at)  # the same step on the moved inputs: the second near step
    assert not rule.revise(at, still, off, off)  # and back: revising twice replaces, never adds
    assert rule.update(at, still, at, at) is False and rule.update(at, still, at, at) is True


def _pressing(t, short=0.04):
    """A static grasp, the tcp held ``short`` m before it on the approach axis."""
    obs = _obs(t, 0.08)
    obs["tcp_pose"] = make_transform(R_GRASP, np.array([1.0 - short, 0.0, 0.8]))
    return obs


def test_a_blocked_approach_backs_off_to_the_standoff_and_comes_back():
    agent = GraspAgent(backoff_after=0.1, backoff_tol=0.03)
    agent.reset()
    t, phases = 0.0, []
    while t < 0.2:
        a = agent.act(_pressing(t))
        phases.append(agent.phase)
        t += 0.02
    assert phases[:5] == ["approach"] * 5 and agent.phase == "reopen" and agent.backoffs == 1 and not a["close"]
    # Backing off: the target is the grasp moved back along its approach axis by the stand-off.
    a = agent.act(_pressing(t))
    assert np.allclose(a["tcp_target"][:3, 3], [1.0 - agent.standoff, 0.0, 0.8], atol=1e-9)
    # After reopen_time it approaches again, the target back on the grasp.
    a = agent.act(_pressing(t + agent.reopen_time + 0.02))
    assert agent.phase == "approach" and np.allclose(a["tcp_target"][:3, 3], [1.0, 0.0, 0.8], atol=1e-9)


def test_without_backoff_or_when_the_tcp_follows_its_target_nothing_backs_off():
    for agent, short in ((GraspAgent(), 0.04), (GraspAgent(backoff_after=0.1), 0.01)):
        agent.reset()
        for k in range(30):
            agent.act(_pressing(0.02 * k, short))
        assert agent.backoffs == 0 and agent.phase != "reopen"


def test_bad_backoff_settings_are_refused():
    import pytest

    for kwargs in ({"backoff_after": -1.0}, {"backoff_tol": 0.0}, {"backoff_range": float("nan")}):
        with pytest.raises(ValueError, match="backoff"):
            GraspAgent(**kwargs)


def _moving_obs(t, visible, v=np.array([0.0, 0.1, 0.0])):
    """The object's centre at (1.0, 0.0, 0.8) + v t, seen or not; the tcp 0.3 m short of it at t = 0."""
    c = np.array([1.0, 0.0, 0.8]) + v * t
    T_obj = make_transform(np.eye(3), c)
    return {
        "time": np.array([t]), "q": np.r_[np.zeros(9), 0.08], "tcp_pose": make_transform(R_GRASP, [0.7, 0.0, 0.8]),
        "object_pose": T_obj, "object_position": c, "object_visible": np.array([int(visible)]),
        "g_cur": np.zeros(9), "g_cur_valid": np.array([0]),
    }


def _lose(agent, seen_until=0.5, until=2.3, dt=0.02):
    """Show the moving object until ``seen_until`` s, then hide it; the last action."""
    agent.reset()
    t = 0.0
    while t <= until + 1e-9:
        a = agent.act(_moving_obs(t, t <= seen_until + 1e-9))
        t += dt
    return a, t - dt


def test_an_object_lost_close_by_is_looked_for_where_it_went():
    agent = GraspAgent()  # the lost-object search is on by default
    a, t = _lose(agent)
    assert agent.last_mode == "search"
    # The last sighting (t = 0.5 s) carried along its velocity (0.1 m/s, fitted from the
    # sightings) for the 1.8 s since: looked at from look_distance, the gaze on it.
    where = np.array([1.0, 0.1 * t, 0.8])
    assert np.allclose(a["gaze_point"], where, atol=1e-6)
    p_tcp = np.array([0.7, 0.0, 0.8])
    d = (where - p_tcp) / np.linalg.norm(where - p_tcp)
    assert np.allclose(a["tcp_target"][:3, 3], where - agent.look_distance * d, atol=1e-6)
    assert np.allclose(a["tcp_target"][:3, 2], d, atol=1e-6)
    # After look_time of searching: the sweep, about the bearing of that point.
    a, t = _lose(agent, until=2.1 + agent.look_time + 0.1)
    assert agent.last_mode == "search" and a.get("gaze_point") is None and "base_command" in a


def test_without_the_lost_object_search_the_sweep_starts_at_once():
    from dynamoma.agents import NO_LOST_OBJECT_SEARCH

    agent = GraspAgent(**NO_LOST_OBJECT_SEARCH)
    a, _ = _lose(agent)
    assert agent.last_mode == "search" and a.get("gaze_point") is None and "base_command" in a


def test_an_object_lost_far_away_is_swept_for():
    agent = GraspAgent(search_extrapolate=2.0, look_range=0.2)  # the lost object is about 0.4 m from the tcp
    a, _ = _lose(agent)
    assert a.get("gaze_point") is None and "base_command" in a


def test_bad_lost_object_search_settings_are_refused():
    import pytest

    for kwargs in ({"search_extrapolate": -1.0}, {"look_range": float("inf")}, {"look_range": 0.6, "look_time": 0.0},
                   {"look_range": 0.6, "look_distance": 0.0}, {"look_time": float("nan")}):
        with pytest.raises(ValueError, match="lost-object search"):
            GraspAgent(**kwargs)
