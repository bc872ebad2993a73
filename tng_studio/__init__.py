"""TNG Studio: teach a simulated robot routes, then send it to a goal given as a picture.

Implements the Topological Navigation Graph framework (Daniušis et al., Autonomous Robots 2021).
"""

__version__ = "0.1.0"
