"""ROS-free core of the iterative assist-as-needed controller with interaction factor.

Cao, Cheng, Yang et al., Sci China Tech Sci 64:836-846 (2021). Imports no rclpy: the nodes, the
offline runner and the tests share these equations.

- :mod:`params`: the parameter schema (names, types, units, ranges, defaults); :mod:`scenario`: a
  validated experiment; :mod:`ticks`: the tick grid (stamp ↔ tick ↔ trial, phase).
- :mod:`robot`, :mod:`control`, :mod:`observer`, :mod:`patient` (:mod:`replay`): the equations, in
  component form against :mod:`ops` (floats, or (B,) arrays for a batch).
- :mod:`plant`, :mod:`controller`, :mod:`metrics`: the plant, the controller and a trial's metrics as
  the nodes run them; :mod:`offline`: the same tick loop without ROS; :mod:`batch`: B runs at once.
- :mod:`cli`, :mod:`report`, :mod:`paper`, :mod:`plain`: command line, tables and figures, the
  paper's numbers, a plain matrix-form oracle.
"""
