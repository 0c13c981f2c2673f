"""Frames, signs and units of the whole project (mirrors ``../shared/CONVENTIONS.md``).

Pixels
    ``(u, v)`` = (column, row), the centre of the top-left pixel is ``(0, 0)``.
Frames
    ``cam``: KITTI rectified camera frame, x right, y down, z forward, metres.
    ``level``: same origin, pitch and roll relative to the road removed (yaw kept); y is the road
    normal pointing down. ``X_cam = R_cam_level @ X_level`` with ``R_cam_level = Rz(roll) @ Rx(pitch)``.
Signs
    ``pitch > 0`` tilts the optical axis down toward the road (horizon above the principal point);
    ``roll > 0`` makes the horizon descend to the right.
The seed paper's ``A``
    MonoEF (CVPR 2021, eq. 3) maps camera to ground coordinates, i.e. ``A = R_cam_level.T``. The
    matrix printed in the paper is not orthonormal (its first row has a sign typo); we use the
    composition above instead.
Lines
    A 3-vector ``l`` with ``l @ [u, v, 1] = 0`` and ``hypot(l[0], l[1]) = 1``.
Units
    Radians and metres in code; degrees only in CLI flags, ``*_deg`` fields and printed reports.
"""

#: Camera height above the road of the KITTI recording car, metres (Geiger et al., IJRR 2013).
KITTI_CAM_HEIGHT_M = 1.65

#: Image size of most KITTI colour frames, (width, height) px.
KITTI_IMAGE_SIZE = (1242, 375)

#: Default horizontal field of view assumed for an uncalibrated dashcam, degrees.
DEFAULT_DASHCAM_HFOV_DEG = 70.0

#: Random tilts (``geomono perturb``, ``geomono synth``) are clipped to +-this, degrees: an ``attitude.csv``
#: angle of 90 or more is refused (4.45 sigma at the largest ``--sigma-deg``, 20).
DRAWN_TILT_LIMIT_DEG = 89.0
