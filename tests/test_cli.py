import json

from dynamoma.cli import main


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["dofs"] == {"base": 3, "arm": 6, "gripper": 1, "nq": 10, "nu": 8}
    assert info["base"]["v_max_mps"] == 1.0 and info["base"]["omega_max_radps"] == 1.5
    assert info["frames"]["tcp"] == "tcp" and info["camera"]["fovy_deg"] == 58.0
    assert set(info["arm_limits"]) == {
        "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"
    }


def test_info_text_and_bad_robot_file(capsys, tmp_path):
    assert main(["info"]) == 0
    assert "differential drive" in capsys.readouterr().out
    assert main(["info", "--robot", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_eval_predictor_refuses_an_unknown_backend_before_loading_data(capsys, tmp_path):
    missing = str(tmp_path / "absent.npz")
    assert main(["eval-predictor", "--data", missing, "--backends", "onnxruntime,tensorrt"]) == 2
    assert "unknown predictor backend 'tensorrt'" in capsys.readouterr().err
    assert main(["eval-predictor", "--data", missing, "--backends", ","]) == 2
    assert "no backend given" in capsys.readouterr().err
