"""hoidata: pure, importable pieces of the hoi toolkit.

Source readers (GRAB, HO3D, synthetic), MANO through smplx, geometry, filters,
clips and windows, perturbation, KD-tree features, metrics, the Zarr store and
the torch Dataset. Nothing here imports ``pipelines``, ``hstnet`` or ``cli``.

Stores are read through :func:`open_store` (a :class:`Store`; docs/store.md).
"""

__version__ = "0.1.0"

from .reader import Split, Store, View, open_store  # noqa: E402

__all__ = ["open_store", "Store", "Split", "View", "__version__"]
