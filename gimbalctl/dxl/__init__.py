"""``dxl://`` — the gimbal's X-series servos through dynamixel-sdk, Protocol 2.0.

* :mod:`~gimbalctl.dxl.bus` — :class:`DynamixelBus`, the ``dxl://`` backend (options,
  start-up, the cycle, faults, recovery, safety);
* :mod:`~gimbalctl.dxl.port` — :class:`DynamixelPort`: packets, sync write, (fast) sync
  read, status parsing, the SDK's result codes in one place;
* :mod:`~gimbalctl.dxl.scan` — finding servos on a port;
* :mod:`~gimbalctl.dxl.usb` — the adapter's latency timer and the serial ports.

Register addresses, sizes and model facts: :mod:`gimbalctl.control_table`. Import from the
modules (``from gimbalctl.dxl.bus import DynamixelBus``); the URL registry of
:mod:`gimbalctl.bus` imports this backend only when a ``dxl://`` URL is opened.
"""
