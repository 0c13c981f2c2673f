"""Everything torch: the CenterNet-style monocular 3D detector and the learned attitude regressor.

Importing any module of the package imports torch first (about a second), with Ctrl-C held back until it is done
(:func:`geomono.interrupts.deferred`): the pure modules (``config``, ``encoding``) pay it too.
"""

from geomono import interrupts

with interrupts.deferred():  # a Ctrl-C in the middle of torch's import aborted the process (geomono.interrupts)
    import torch  # noqa: F401
