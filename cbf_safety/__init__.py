"""cbf_safety: Control Barrier Function safety filter for industrial arms."""

__version__ = '0.1.0'
