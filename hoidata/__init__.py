"""hoidata: pure, importable pieces of the hoi toolkit.

Source readers (GRAB, HO3D, synthetic), MANO through smplx, geometry, filters,
clips and windows, perturbation, KD-tree features, metrics, the Zarr store and
the torch Dataset. Nothing here imports ``pipelines``, ``hstnet`` or ``cli``.
"""

__version__ = "0.1.0"
