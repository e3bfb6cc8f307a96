"""``eval-predictor``'s goal check: per setting against the best model-based predictor."""

from dynamoma.predict.evaluate import goal_check


def _row(ade):
    return {"ade_cm": ade}


def test_goal_check_compares_each_setting_with_its_reference():
    preds = {
        "lin": {"curved": _row(8.0), "frontal": _row(4.0)},
        "kf": {"curved": _row(7.0), "frontal": _row(3.0)},
        "twist": {"curved": _row(9.0), "frontal": _row(5.0)},
        "velocity": {"curved": _row(7.5), "frontal": _row(5.5)},
        "dynamoma": {"curved": _row(5.2), "frontal": _row(5.1), "all": {"switch_rate": 0.08}},
    }
    g = goal_check({"predictors": preds})
    # DOMM+: 25 % below the best of lin / kf / twist / velocity (kf, 7.0 cm): 5.2 <= 5.25.
    assert g["curved"]["reference"] == "kf" and g["curved"]["met"]
    # The paper's settings: no worse than the better of twist and velocity (twist, 5.0 cm),
    # whatever lin and kf do.
    assert g["frontal"]["reference"] == "twist" and not g["frontal"]["met"]
    assert g["switch_rate"]["met"] and set(g) == {"curved", "frontal", "switch_rate"}
    preds["dynamoma"]["curved"] = _row(5.3)
    assert not goal_check({"predictors": preds})["curved"]["met"]
    # A better velocity baseline becomes the reference of both goals.
    preds["velocity"] = {"curved": _row(6.0), "frontal": _row(4.0)}
    preds["dynamoma"]["curved"] = _row(5.2)
    g = goal_check({"predictors": preds})
    assert g["curved"]["reference"] == "velocity" and not g["curved"]["met"]  # 5.2 > 4.5
    assert g["frontal"]["reference"] == "velocity" and not g["frontal"]["met"]
    # So does the velocity fitted on the last sightings, the best of them here.
    preds["sighted"] = {"curved": _row(5.0), "frontal": _row(3.5)}
    g = goal_check({"predictors": preds})
    assert g["curved"]["reference"] == g["frontal"]["reference"] == "sighted"
    assert g["curved"]["reference_ade_cm"] == 5.0 and not g["curved"]["met"]
    assert goal_check({"predictors": {"lin": {}}}) == {}
