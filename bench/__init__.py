"""Benchmarks: each prints a table of a figure, the anchor it is compared with and their
ratio, measured side by side in one run. The CLIs reach them as ``linktest bench``,
``sitl bench [--closed-loop]`` and ``perception bench``.

Layering: a benchmark may import any package; no product package imports ``bench``
except from its CLI's ``bench`` command (tested in tests/test_layering.py).

=================  =====================================================================
module             times
=================  =====================================================================
`link`             MAVLink frame parsing: ours against pymavlink's
`world`            the world's real-time factor against a bare JSBSim loop
`closed_loop`      the closed loop with the CNN node in it, and its per-task breakdown
`render`           the renderer and the sensor model, ms a frame
`perception`       renderer, inference and training speed against their anchors
=================  =====================================================================
"""
