"""Metrics: KITTI 3D object AP (``kitti_ap``) and attitude errors (``attitude``)."""
