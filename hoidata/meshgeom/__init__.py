"""Exact geometry of closed triangle meshes, for the volume and contact metrics
(:mod:`hoidata.metrics`).

Meshes are ``verts (V,3)`` metres, ``faces (F,3)`` int; the volume tests need closed meshes
(every directed edge matched by its reverse): MANO's wrist is sealed first
(:func:`hoidata.meshgeom.topology.seal_wrist`). Structures built from a mesh (voxel grids, xy
bins, closest-point indices) are kept per process in :class:`hoidata.cache.BoundedCache`
caches keyed by a digest of the arrays.

Modules
-------
* :mod:`~hoidata.meshgeom.topology`: directed edges, closedness, sealing MANO's wrist, input checks.
* :mod:`~hoidata.meshgeom.inside`: the exact crossing predicate along vertical lines, the
  point-in-mesh test :func:`~hoidata.meshgeom.inside.points_inside` and the generalised
  winding number (the independent reference).
* :mod:`~hoidata.meshgeom.voxels`: solid (and, through trimesh, surface) voxelisation of an
  object on the lattice ``pitch * (i, j, k)`` and counts of its voxels inside hand meshes.
* :mod:`~hoidata.meshgeom.distance`: exact closest points and signed distance (positive
  outside, negative inside: the opposite of ``trimesh.proximity.signed_distance``).

Inside tests
------------
Voxel centres lie on the lattice ``pitch * (i, j, k)`` (integers) of the object's local frame,
so results do not depend on the mesh's bounding box. Which lattice points a closed mesh contains
is decided by counting signed crossings of the mesh along each lattice column (a ray along +z)
with *exact* integer predicates (vertex xy quantised to 2^-16 voxel, i.e. ~30 nm at 2 mm) and a
symbolic perturbation for ties, so a column through an edge or vertex is never counted twice or
missed; the nonzero winding rule decides inside. The same routine voxelises the object once and,
per frame, runs the hand mesh's columns against the object's voxels (a prefix sum along z turns
each inside interval of the hand into a voxel count), so IV costs O(hand triangles) per frame.
:func:`~hoidata.meshgeom.inside.points_inside` applies the same exact predicate to arbitrary
points (triangles binned by xy); it is the path for off-lattice centres and the inside test of
the penetration depth. :func:`~hoidata.meshgeom.inside.winding_number` (generalised winding
number, O(points x triangles)) is the independent reference; the three agree except for points
lying exactly on a surface.
"""
