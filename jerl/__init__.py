"""jerl: evolutionary reinforcement learning (EvoRainbow and its mechanisms) end to end in JAX."""
__version__ = "0.1.0"
