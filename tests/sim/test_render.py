import numpy as np
from PIL import Image

from dynamoma.sim.render import render_robot


def test_render_robot_writes_a_picture_with_the_robot_in_it(tmp_path):
    out = render_robot(tmp_path / "robot.png", width=320, height=240)
    img = np.asarray(Image.open(out))
    assert img.shape == (240, 320, 3)
    # Not a blank frame: the dark chassis and the light floor are both there.
    assert img.min() < 60 and img.max() > 180 and img.std() > 20
