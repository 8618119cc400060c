"""aoibench: a benchmark suite for multi-UAV Age-of-Information trajectory planning (P1)."""

__version__ = "0.1.0"
