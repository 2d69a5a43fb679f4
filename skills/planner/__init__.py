"""Incoming balls at deployment (TaskNPoint, sec. 5): estimate, predict, select and time.

- ``ballistics``: the ball model (restitution and floor friction, calibrated on the
  simulation's ball) and the predicted flight with its bounces;
- ``filter``: a Kalman filter on a tracker's position fixes (noise, latency, dropouts);
- ``select``: each skill's closest approach, feasibility (too late, out of reach), the choice
  and its lock.

Domain core: no server imports.
"""
