"""gimbalctl: SO(3) trajectories, singularity-robust decomposition and streaming for three-axis Dynamixel gimbals."""
__version__ = "0.1.0"
