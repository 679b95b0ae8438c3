"""Simulated gimbal hardware: MuJoCo model, X-series firmware, sim:// bus, Protocol 2.0 emulator.\n\nInstalled as the import package ``gimbalctl_sim`` (the folder is ``sim/``)."""
