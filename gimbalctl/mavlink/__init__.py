"""The MAVLink Gimbal Protocol v2 gimbal device (``gimbalctl mavlink``).

* :mod:`.status` — the protocol's flag numbers and how this gimbal's state becomes them (no pymavlink);
* :mod:`.attitude` — GIMBAL_DEVICE_SET_ATTITUDE read into a command, targets clipped to the reachable;
* :mod:`.vehicle` — AUTOPILOT_STATE_FOR_GIMBAL_DEVICE as the stabilisation's base attitude;
* :mod:`.link` — the connection (pymavlink, MAVLink 2);
* :mod:`.motion` — what moves the gimbal: live control, or stabilised pointing for earth-frame locks;
* :mod:`.device` — the protocol's state machine.

Only :mod:`.link` and :mod:`.device` import pymavlink (``pip install 'gimbalctl[mavlink]'``); nothing
here is imported by ``import gimbalctl``.
"""
