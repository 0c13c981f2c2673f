"""geomono: monocular 3D object detection that is immune to the camera's pitch and roll.

The pipeline, in data-flow order (one module per stage):

1. ``images`` / ``video``     an image or a video frame, and its intrinsics (``camera``, ``kitti``)
2. ``segments``               line segments (OpenCV LSD / FastLineDetector), ``(N, 4)`` px
3. ``vanishing``              seeded RANSAC (``ransac``) -> forward / vertical vanishing points
4. ``attitude``               vanishing points -> horizon -> pitch, roll (yaw) with uncertainties
5. ``smoothing``              a Kalman filter over a video's attitudes
6. ``rectify``                ``H_level_cam = K R_cam_level^T K^-1``: the image a level camera would see
7. ``pipeline``               any detector (``detector/``) on the rectified image
8. ``boxes``                  boxes rotated back from the level frame into the camera frame

Around it: ``runner`` runs it over a video (``geomono run``; its files ``run_folder``, its threads
``background``), ``synth`` and ``perturb`` make data with known attitude, ``metrics`` and ``compare``
score it, ``cli`` holds one thin module per command.

Frames, signs and units: ``geomono.conventions`` (mirrors ``CONVENTIONS.md``).
"""

__version__ = "0.1.0"
