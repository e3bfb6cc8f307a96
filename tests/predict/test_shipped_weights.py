"""The shipped predictor weights are package data, and training never writes over them."""

from pathlib import Path

import dynamoma
from dynamoma.predict.diffusion import WEIGHTS_DIR, default_checkpoint
from dynamoma.predict.train import TrainConfig


def test_default_checkpoint_is_package_data(monkeypatch):
    monkeypatch.delenv("DYNAMOMA_PREDICTOR", raising=False)
    package = Path(dynamoma.__file__).resolve().parent
    path = default_checkpoint()
    assert path.is_file() and package in path.resolve().parents
    monkeypatch.setenv("DYNAMOMA_PREDICTOR", "/somewhere/else.pt")
    assert default_checkpoint() == Path("/somewhere/else.pt")


def test_training_does_not_default_to_the_shipped_weights():
    out = Path(TrainConfig().out).resolve()
    assert WEIGHTS_DIR.resolve() not in out.parents
    import tomllib

    for toml in (Path(__file__).resolve().parents[2] / "models" / "predictor").glob("*.toml"):
        out = tomllib.loads(toml.read_text())["out"]
        assert out.startswith("out/"), (toml.name, out)
