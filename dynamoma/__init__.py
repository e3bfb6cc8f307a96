"""dynamoma: mobile manipulation of moving objects.

Layers (data flows one way): ``kinematics`` <- ``control`` / ``predict`` / ``perception``
<- ``sim``. Only ``sim`` imports MuJoCo.
"""

__version__ = "0.1.0"
