"""Lagrangian solid meshes on scikit-fem, with named boundary parts and subdomains.

A :class:`SolidMesh` (:mod:`afsi.meshes.mesh`) is a scikit-fem mesh with **linear geometry**
(``MeshTri``, ``MeshTet``, ``MeshQuad`` or ``MeshHex``), the scalar Lagrange element of the
displacement on it (P1/P2 on simplices, Q1/Q2 on quadrilaterals and hexahedra), and two
dictionaries of named index sets:

- ``boundaries``: name -> sorted facet indices of ``mesh`` (columns of ``mesh.facets``);
- ``subdomains``: name -> sorted element indices (columns of ``mesh.t``); ``"all"`` is always there.

The same sets are attached to the skfem mesh (``mesh.boundaries``, ``mesh.subdomains``), so
skfem's own ``basis.get_dofs("x-")`` and ``FacetBasis(mesh, e, facets="x-")`` work as well.

DoF layout (scikit-fem's, checked by the tests): in the vector space ``ElementVector(element)`` the
components are interleaved, vector DoF ``dim * k + c`` is component ``c`` at scalar DoF ``k``, and
:meth:`SolidMesh.nodes` lists the scalar DoF points ``k`` in that order (vertices first, then edge,
facet and interior points for P2/Q2). These points are the Lagrangian nodes of the
immersed-boundary coupling.

Constructors, one module each by concern (all re-exported here):

- :func:`rectangle`, :func:`box` (:mod:`afsi.meshes.structured`): structured meshes of an
  axis-aligned box, split into triangles (2 per square) / tetrahedra (6 per cube, Kuhn split) for
  P1/P2, or quadrilaterals / hexahedra for Q1/Q2. Boundaries ``"x-"``, ``"x+"``, ``"y-"``,
  ``"y+"`` (, ``"z-"``, ``"z+"``).
- :func:`land_beam` (same module): problem 1 of Land et al. (2015), the beam
  [0, 10] x [0, 1] x [0, 1] mm; :func:`disc`: a disc of triangles.
- :func:`valve_leaflets` (:mod:`afsi.meshes.valve`): the two leaflets of the 2D idealized heart
  valve as one mesh.
- :func:`ventricle` (:mod:`afsi.meshes.ventricle`): the truncated-ellipsoid left ventricle of
  Land et al. (2015), problems 2 and 3, meshed with tetrahedra by gmsh (pip package ``gmsh``,
  imported on first use).
- :func:`read` / :func:`from_meshio` (:mod:`afsi.meshes.io`): any mesh meshio reads (gmsh
  ``.msh``, XDMF, VTU, ...).

Every constructor raises :class:`ValueError` on bad input (unknown element or boundary names,
degenerate or inverted cells, empty meshes), with a message that lists the valid choices.
"""

from __future__ import annotations

from .io import from_meshio, read
from .mesh import ELEMENTS, SolidMesh
from .structured import LAND_BEAM_PROBE, box, disc, land_beam, rectangle
from .valve import VALVE_TIP_PROBE, valve_leaflets, valve_tip_probe
from .ventricle import VENTRICLE_PROBES, truncated_ellipsoid_volume, ventricle, ventricle_fibres, ventricle_volume, wall_coordinate

__all__ = [
    "ELEMENTS",
    "LAND_BEAM_PROBE",
    "SolidMesh",
    "VALVE_TIP_PROBE",
    "VENTRICLE_PROBES",
    "box",
    "disc",
    "from_meshio",
    "land_beam",
    "read",
    "rectangle",
    "truncated_ellipsoid_volume",
    "valve_leaflets",
    "valve_tip_probe",
    "ventricle",
    "ventricle_fibres",
    "ventricle_volume",
    "wall_coordinate",
]
