"""Perception (``python -m services.perception``): objects, approach vectors and caps from the head camera.

:mod:`services.perception.pipeline` holds the pure functions (point cloud, pass-through filter, support
plane, clusters, the simple grasp generator, cap detection); :mod:`services.perception.service` the
queryables around them.  Perception never reads ground truth.
"""

NAME = "perception"
