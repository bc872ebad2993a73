"""TNG Studio: teach a simulated robot routes, then send it to a goal given as a picture.

Implements the Topological Navigation Graph framework (Daniušis et al., Autonomous Robots 2021).
"""

import os

# OpenMP threads that busy-wait slow eager PyTorch several times over whenever another process holds
# a core (the simulator, the studio, a second job), so they sleep instead. It must be set before torch
# is first imported, and every entry point imports this package first.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
