"""Protocol 2.0 packet codec for the emulator: a re-export of :mod:`gimbalctl.protocol2`.

The codec lives in gimbalctl (the real ``dxl://`` backend needs it too, and gimbalctl never
imports the simulator); this module keeps the layout of DESIGN.md, ``sim/protocol.py``.
"""
from gimbalctl.protocol2 import *  # noqa: F401,F403
from gimbalctl.protocol2 import __all__  # noqa: F401
