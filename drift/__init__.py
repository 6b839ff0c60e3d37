"""drift: simulation-aided reinforcement learning for autonomous drifting.

A reproducible implementation of Cutler & How, "Autonomous Drifting using
Simulation-Aided Reinforcement Learning" (ICRA 2016), with a lab for comparing
vehicle models with measured logs.
"""

__version__ = "0.1.0"
