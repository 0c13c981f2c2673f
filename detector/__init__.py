"""Everything torch: the CenterNet-style monocular 3D detector and the learned attitude regressor."""

from geomono import interrupts

with interrupts.deferred():  # a Ctrl-C in the middle of torch's import aborted the process (geomono.interrupts)
    import torch  # noqa: F401
