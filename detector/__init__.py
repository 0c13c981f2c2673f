"""Everything torch: the CenterNet-style monocular 3D detector and the learned attitude regressor."""
