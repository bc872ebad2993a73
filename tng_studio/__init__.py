"""TNG Studio: teach a simulated robot routes, then send it to a goal given as a picture.

Implements the Topological Navigation Graph framework (Daniušis et al., Autonomous Robots 2021).
"""

import os

# OpenMP threads that busy-wait slow eager PyTorch ~5x whenever another process holds a core (the
# simulator, the studio, a second job): measured 134 ms vs 25 ms per encoder pass. It must be set
# before torch is first imported, and every entry point imports this package first.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
