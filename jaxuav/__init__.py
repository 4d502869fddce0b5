"""jaxuav: multi-UAV path planning with multi-agent PPO, entirely in JAX."""

__version__ = "0.1.0"
