"""Calibration of attitude estimates against KITTI odometry ground-truth poses.

In data-flow order:

1. ``odometry``     poses/XX.txt, calib.txt, times.txt readers; KITTI and TUM trajectory writers (evo)
2. ``estimates``    ``geomono attitude`` / ``geomono run`` JSONL records -> per-frame estimates
3. ``reference``    poses + mounting attitude -> per-frame ground-truth pitch, roll, yaw
4. ``fit``          association by index or time, robust mount fit (Huber, Tukey, median), time offset
5. ``report``       residual statistics, angular error per metre driven, tables, plots
6. ``calibration``  one run of all of the above (``geomono calibrate``)
7. ``simulate``     a seeded synthetic drive with a known mount, for tests and benchmarks

The mounting file that ``geomono calibrate --mount-out`` writes is read by ``geomono.mount`` (``geomono``
never imports ``calib``); :func:`read_mount` and :func:`write_mount` are re-exported here.
"""

from geomono.mount import Mount, read_mount, write_mount

__all__ = ["Mount", "read_mount", "write_mount"]
