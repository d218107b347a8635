"""Bodies in flow: held and driven bodies, several bodies in one immersed solid, and the forces
on them.

* :class:`Penalty`: a body (or some of its subdomains) held at its reference configuration or
  driven along a prescribed motion ``Y(X, t)`` (the target position of the material point ``X``
  at time ``t``: translating, rotating, oscillating) by a penalty over its whole area or volume,
  ``b_A = -kappa w_A (chi_A - Y(X_A, t))`` with ``w_A`` the node's share of the held part's
  measure (the mass matrix lumped by scaling its diagonal to the measure, positive at every
  node); its tangent ``kappa diag(w)`` on each component. :meth:`Penalty.deviation` says how far the
  body is from its target: whether ``kappa`` is stiff enough.
* :class:`RigidBody`: a body that is nothing but such a penalty: its mesh and its geometry (the
  nodes, probes, its area), no material, no elasticity built.
* :class:`Bodies`: several named bodies (each a :class:`afsi.solid.Solid` or a
  :class:`RigidBody`, with or without a penalty) as the one Lagrangian point set the coupling and
  the integrators see (their nodes concatenated in order); it has the interface of a solid for
  them (``force``, ``tangent``, ``positions``, ``X``, ``u``).
* :func:`hydrodynamic_force`: the force the fluid exerts on a body, the negative of what it spreads
  into the fluid (``-sum_A b_A`` over its nodes: the elastic stresses sum to zero, so what is left
  is its penalty, tethers and loads), and in 3D (and as a scalar in 2D) its moment about a point;
  :func:`part_shares` splits it over named parts (subdomains) of a body.

Every array here is Lagrangian and replicated (the same on every MPI rank), so one code serves
both back ends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import skfem

from afsi.solid import positions_at

__all__ = [
    "MARKERS",
    "Bodies",
    "Constraint",
    "HeldRows",
    "Hold",
    "Member",
    "Penalty",
    "RigidBody",
    "hydrodynamic_force",
    "lumped_measure",
    "part_shares",
]

FloatArray = npt.NDArray[np.float64]
Motion = Callable[[FloatArray, float], FloatArray]

MARKERS = ("surface", "volume")
"""Where an exact hold's markers are (:class:`Constraint`): on the held part's surface alone, or
over all of it (the surface's first): a ring of markers leaves the fluid inside free to move, and
that inside flow makes a held cylinder's drag high by a part that grows with the Reynolds number
(docs/numerics.md, bodies in flow)."""


@skfem.BilinearForm
def _mass(u, v, w):
    return u * v


def lumped_measure(mesh, elements: npt.ArrayLike | None = None, intorder: int | None = None) -> tuple[FloatArray, FloatArray]:
    """The nodes' positions ``(n, d)`` of ``mesh`` (a :class:`afsi.meshes.SolidMesh`) and their
    shares ``(n,)`` of the area (volume) of its elements ``elements`` (None: all): the mass matrix
    lumped by scaling its diagonal to the part's measure (Hinton, Rock and Zienkiewicz 1976; one
    element type a mesh, so one scale). Positive at every node of the part: the row sums of the
    consistent P2 mass vanish at the vertices, which would hold them by their neighbours only, and
    a body's surface nodes drift along the flow."""
    kw = {} if elements is None else {"elements": np.asarray(elements)}
    basis = skfem.Basis(mesh.mesh, mesh.element, intorder=mesh.default_intorder(intorder), **kw)
    M = sp.csr_matrix(_mass.assemble(basis))
    diag = M.diagonal()
    return np.ascontiguousarray(basis.doflocs.T), diag * (float(M.sum()) / diag.sum())


class Hold:
    """What holds a body (or some of its subdomains) at its reference configuration or drives it
    along a prescribed motion: the held part of ``mesh`` (a :class:`afsi.meshes.SolidMesh`; the
    elements ``elements``, None: all of them), its nodes, their weights and their targets.
    ``motion(X, t)``: the target positions ``(d, m)`` of the reference points ``X`` ``(d, m)`` at
    time ``t`` (None: held at ``X``). :class:`Penalty` and :class:`Constraint` are the two ways."""

    def __init__(self, mesh, motion: Motion | None = None, elements: npt.ArrayLike | None = None, intorder: int | None = None) -> None:
        self.motion, self.dim = motion, mesh.dim
        self.X, self.weights = lumped_measure(mesh, elements, intorder)
        self.measure = float(self.weights.sum())  # the held part's area (volume)
        self.nodes = np.flatnonzero(self.weights > 0)  # the held part's nodes
        self._target: tuple[float | None, FloatArray] = (None, self.X)  # (t, Y(t)): the last target
        self._mesh, self._elements = mesh, None if elements is None else np.asarray(elements)

    @property
    def elements(self) -> npt.NDArray[np.int64]:
        """The held part's elements (indices into the body's mesh)."""
        return np.arange(self._mesh.mesh.t.shape[1]) if self._elements is None else self._elements

    def surface(self) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """The nodes on the held part's boundary (its elements' facets that no other of its
        elements shares) and their outward unit normals ``(k, d)`` (the mean of their facets')."""
        m = self._mesh.mesh
        elements = np.arange(m.t.shape[1]) if self._elements is None else self._elements
        faces, count = np.unique(m.t2f[:, elements].ravel(), return_counts=True)
        faces = faces[count == 1]
        basis = skfem.Basis(m, self._mesh.element)
        nodes = np.unique(basis.get_dofs(faces).flatten())
        facet_nodes = [basis.get_dofs(np.array([f])).flatten() for f in faces]
        if self.dim == 2:  # along the boundary's loops, so that a thinning walks along them
            nodes = _along_loops(nodes, facet_nodes, m.facets[:, faces])
        where = {int(n): i for i, n in enumerate(nodes)}
        normals = np.zeros((nodes.size, self.dim))
        in_part = np.zeros(m.t.shape[1], bool)
        in_part[elements] = True
        first = m.f2t[0, faces]
        owner = np.where(in_part[first], first, m.f2t[1, faces])  # the part's element at each facet
        centroid = m.p[:, m.t[:, owner]].mean(axis=1)  # (d, facets)
        for j, f in enumerate(faces):
            p = m.p[:, m.facets[:, f]]  # (d, vertices)
            if self.dim == 2:
                t = p[:, 1] - p[:, 0]
                n = np.array([t[1], -t[0]])
            else:
                n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            if n @ (p.mean(axis=1) - centroid[:, j]) < 0:
                n = -n
            for a in facet_nodes[j]:
                normals[where[int(a)]] += n / np.linalg.norm(n)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        return nodes, normals

    def target(self, t: float) -> FloatArray:
        """The target positions ``(n, d)`` of all the mesh's nodes at time ``t`` (evaluated once a
        time: the force and the deviations of a step ask for the same one)."""
        if self.motion is None or self._target[0] == t:
            return self._target[1]
        Y = np.asarray(self.motion(self.X.T, t), dtype=float)
        self._target = (t, np.ascontiguousarray(np.broadcast_to(Y, self.X.T.shape).T))
        return self._target[1]

    def force(self, chi: FloatArray, t: float) -> FloatArray:
        """The hold's nodal force ``b`` ``(n, d)`` at the nodal positions ``chi`` ``(n, d)``."""
        raise NotImplementedError

    def tangent(self) -> sp.csr_matrix:
        """``-d b / d chi`` (flat node-major)."""
        raise NotImplementedError

    def deviation(self, chi: FloatArray, t: float) -> float:
        """The largest distance of a held node from its target (on a body's surface, where the
        flow drags the nodes along it, larger than inside)."""
        d = chi[self.nodes] - self.target(t)[self.nodes]
        return float(np.sqrt((d * d).sum(axis=1).max())) if d.size else 0.0

    def rms_deviation(self, chi: FloatArray, t: float) -> float:
        """The root mean square of the nodes' distances from their targets over the held part
        (weighted by the nodes' shares of its measure)."""
        d = chi - self.target(t)
        return float(np.sqrt(np.einsum("a,ai,ai->", self.weights, d, d) / self.measure))


def _along_loops(nodes: npt.NDArray[np.int64], facet_nodes: list, vertices: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The boundary ``nodes`` of a 2D part in the order of a walk along each of its loops
    (``facet_nodes``: each boundary facet's nodes, its two vertices first; ``vertices`` ``(2, f)``)."""
    by_vertex: dict[int, list[int]] = {}
    for f, (a, b) in enumerate(vertices.T):
        by_vertex.setdefault(int(a), []).append(f)
        by_vertex.setdefault(int(b), []).append(f)
    used = np.zeros(len(facet_nodes), bool)
    order: list[int] = []
    for start in range(len(facet_nodes)):
        if used[start]:
            continue
        v = int(vertices[0, start])
        facet: int | None = start
        while facet is not None:
            used[facet] = True
            a, b = (int(x) for x in vertices[:, facet])
            inner = [int(x) for x in facet_nodes[facet] if int(x) not in (a, b)]
            order += [v, *inner]
            v = b if v == a else a
            facet = next((g for g in by_vertex.get(v, []) if not used[g]), None)
    walk = list(dict.fromkeys(order))  # each node once, in the walk's order
    rest = np.setdiff1d(nodes, walk)
    return np.concatenate([np.asarray(walk, dtype=np.int64), rest]).astype(np.int64)


class Penalty(Hold):
    """``b_A = -kappa w_A (chi_A - Y(X_A, t))`` over the held part (see :class:`Hold`): a spring
    of stiffness ``kappa`` per unit area (volume) to the target, a soft hold whose deviation
    grows with the force on the body, and whose stiffness limits an explicit step."""

    def __init__(self, mesh, kappa: float, motion: Motion | None = None, elements: npt.ArrayLike | None = None, intorder: int | None = None) -> None:
        kappa = float(kappa)
        if not (np.isfinite(kappa) and kappa > 0):
            raise ValueError(f"penalty: kappa must be a positive number, got {kappa!r}")
        super().__init__(mesh, motion, elements, intorder)
        self.kappa = kappa
        self._K = sp.diags(np.repeat(kappa * self.weights, self.dim), format="csr")

    def force(self, chi: FloatArray, t: float) -> FloatArray:
        """``b`` ``(n, d)`` at the nodal positions ``chi`` ``(n, d)``."""
        return -self.kappa * self.weights[:, None] * (chi - self.target(t))

    def tangent(self) -> sp.csr_matrix:
        """``-d b / d chi = kappa diag(w)`` on each component (flat node-major)."""
        return self._K

    def energy(self, chi: FloatArray, t: float) -> float:
        d = chi - self.target(t)
        return 0.5 * self.kappa * float(np.einsum("a,ai,ai->", self.weights, d, d))


class Constraint(Hold):
    """The exact hold: the held nodes' force is the Lagrange multiplier ``lambda`` that makes the
    fluid's velocity interpolated at them carry them to their targets in each step (the
    integrators solve for it, :class:`afsi.integrators.ImplicitNodes`), to ``tolerance`` (the largest
    distance from the target a step may leave, in lattice spacings). No stiffness, no step limit
    of its own. :meth:`force` is the next step's first guess of the multiplier (the last step's,
    extrapolated in time where that guesses better: :meth:`afsi.integrators.ImplicitNodes._guess`),
    zero off the held nodes; its tangent is zero (the multiplier is not a function of the positions).
    ``retract``: lattice spacings its surface nodes move inward (a rigid body's); ``markers``: where
    the multiplier acts (:data:`MARKERS`: the surface, the default, or the whole held part)."""

    def __init__(
        self,
        mesh,
        motion: Motion | None = None,
        elements: npt.ArrayLike | None = None,
        intorder: int | None = None,
        tolerance: float = 1e-3,
        retract: float = 0.0,
        markers: str = "surface",
    ) -> None:
        tolerance, retract = float(tolerance), float(retract)
        if markers not in MARKERS:
            raise ValueError(f"constraint: markers must be one of {', '.join(MARKERS)}, got {markers!r}")
        if not (np.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"constraint: tolerance must be a positive number (lattice spacings), got {tolerance!r}")
        if not (np.isfinite(retract) and retract >= 0):
            raise ValueError(f"constraint: retract must be a number >= 0 (lattice spacings), got {retract!r}")
        super().__init__(mesh, motion, elements, intorder)
        self.tolerance, self.retract, self.markers = tolerance, retract, markers
        self.retracted_by = 0.0  # how far its surface was moved inward (once: :meth:`retracted`)
        n = self.X.shape[0]
        self.multiplier: FloatArray = np.zeros((n, self.dim))  # the next step's first guess of the force on the nodes
        self._K = sp.csr_matrix((n * self.dim, n * self.dim))

    def force(self, chi: FloatArray, t: float) -> FloatArray:
        return self.multiplier.copy()

    def candidates(self) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """The nodes the markers are chosen from, surface nodes first (along the boundary's
        loops), and their outward normals ``(k, d)`` (zero inside): the :meth:`surface` alone,
        or with ``markers = "volume"`` the part's other nodes after it."""
        nodes, normals = self.surface()
        if self.markers == "surface":
            return nodes, normals
        inside = np.setdiff1d(self.nodes, nodes)
        return np.concatenate([nodes, inside]), np.concatenate([normals, np.zeros((inside.size, self.dim))])

    def retracted(self, nodes: npt.NDArray[np.int64], shift: FloatArray) -> None:
        """Moves the reference (and so the target) of ``nodes`` by ``-shift`` ``(k, d)``."""
        self.X = self.X.copy()
        self.X[nodes] -= shift
        self._target = (None, self.X)
        self.retracted_by = float(np.linalg.norm(shift, axis=1).max(initial=0.0))

    def tangent(self) -> sp.csr_matrix:
        return self._K


class RigidBody:
    """A body with a mesh and nothing else (no material): what holds or drives it is its
    :class:`Penalty`, which :class:`Bodies` adds. Its own force and tangent are zero."""

    material = None
    volumetric = None
    fibres: dict[str, FloatArray] = {}  # noqa: RUF012 - none, shared and never changed

    def __init__(self, mesh, intorder: int | None = None) -> None:
        self.mesh, self.dim = mesh, mesh.dim
        self.intorder = mesh.default_intorder(intorder)
        self.scalar = mesh.scalar_basis(self.intorder)
        self.n_nodes = int(self.scalar.N)
        self.X: FloatArray = np.ascontiguousarray(self.scalar.doflocs.T)
        self.u: FloatArray = np.zeros(self.n_nodes * self.dim)

    def positions(self, u: FloatArray | None = None) -> FloatArray:
        return self.X + (self.u if u is None else u).reshape(-1, self.dim)

    def force(self, positions: FloatArray, load: float = 1.0, where: str = "") -> FloatArray:
        return np.zeros((self.n_nodes, self.dim))

    def tangent(self, u: FloatArray | None = None, load: float = 1.0, where: str = "") -> sp.csr_matrix:
        n = self.n_nodes * self.dim
        return sp.csr_matrix((n, n))

    def position_at(self, reference_points: npt.ArrayLike) -> FloatArray:
        return positions_at(self.scalar, self.X, self.u, reference_points)

    def volume(self, u: FloatArray | None = None) -> float:
        """``int det(I + grad u) dX``: the current area (volume)."""
        u = (self.u if u is None else u).reshape(-1, self.dim)
        grads = [self.scalar.interpolate(u[:, i]).grad for i in range(self.dim)]  # each (d, nel, nqp)
        F = np.stack(grads, axis=0) + np.eye(self.dim)[:, :, None, None]
        J = np.linalg.det(F.transpose(2, 3, 0, 1))
        return float((J * self.scalar.dx).sum())


@dataclass
class Member:
    """One body of :class:`Bodies`: its ``name``, the ``body`` (a solid or a :class:`RigidBody`),
    its ``hold`` (a :class:`Penalty` or a :class:`Constraint`, or None), and whether its loads
    are functions of time (``load_in_time``: its load factor is then the time, else 1)."""

    name: str
    body: Any
    hold: Hold | None = None
    load_in_time: bool = False


class Bodies:
    """Several bodies as one solid for the coupling: nodes in the order of ``members``."""

    def __init__(self, members: list[Member]) -> None:
        if not members:
            raise ValueError("bodies: no body given")
        dims = {m.body.dim for m in members}
        if len(dims) != 1:
            raise ValueError(f"bodies: all bodies need the same dimension, got {sorted(dims)}")
        self.members = members
        self.dim = dims.pop()
        sizes = [m.body.n_nodes for m in members]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.n_nodes = int(self.offsets[-1])
        self.X: FloatArray = np.concatenate([m.body.X for m in members])
        self.by_name = {m.name: m for m in members}

    def slice(self, name: str) -> slice:
        """The rows of body ``name`` in the concatenated node arrays."""
        i = [m.name for m in self.members].index(name)
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    @property
    def u(self) -> FloatArray:
        return np.concatenate([m.body.u for m in self.members])

    @u.setter
    def u(self, value: FloatArray) -> None:
        v = np.asarray(value, dtype=float).reshape(-1, self.dim)
        for m, a, b in zip(self.members, self.offsets[:-1], self.offsets[1:]):
            m.body.u = v[a:b].ravel().copy()

    def positions(self, u: FloatArray | None = None) -> FloatArray:
        return self.X + (self.u if u is None else u).reshape(-1, self.dim)

    def _load(self, m: Member, t: float) -> float:
        return t if m.load_in_time else 1.0

    def force(self, positions: FloatArray, load: float = 0.0, where: str = "") -> FloatArray:
        """The nodal forces ``(n, d)`` of every body at ``positions``; ``load`` is the time (each
        body's loads and motion are evaluated at it)."""
        out = np.empty((self.n_nodes, self.dim))
        for m, a, b in zip(self.members, self.offsets[:-1], self.offsets[1:]):
            X = positions[a:b]
            F = m.body.force(X, load=self._load(m, load), where=f"{where} (body {m.name})" if where else "")
            if m.hold is not None:
                F = F + m.hold.force(X, load)
            out[a:b] = F
        return out

    def tangent(self, u: FloatArray | None = None, load: float = 0.0, where: str = "") -> sp.csr_matrix:
        """``-d b / d u``, block diagonal over the bodies (flat node-major)."""
        v = (self.u if u is None else u).reshape(-1, self.dim)
        blocks = []
        for m, a, b in zip(self.members, self.offsets[:-1], self.offsets[1:]):
            K = m.body.tangent(v[a:b].ravel(), load=self._load(m, load), where=where)
            if m.hold is not None:
                K = K + m.hold.tangent()
            blocks.append(sp.csr_matrix(K))
        return sp.block_diag(blocks, format="csr")

    def volumes(self) -> dict[str, float | None]:
        """Each body's current area (volume); None where an element is inverted."""
        from afsi.errors import SolidError

        out: dict[str, float | None] = {}
        for m in self.members:
            try:
                out[m.name] = float(m.body.volume())
            except SolidError:
                out[m.name] = None
        return out

    def volume(self, u: FloatArray | None = None) -> float:
        """The bodies' current area (volume) together."""
        v = self.u if u is None else u
        d = self.dim
        return float(sum(m.body.volume(v[a * d : b * d]) for m, a, b in zip(self.members, self.offsets[:-1], self.offsets[1:])))

    def position_at(self, reference_points: npt.ArrayLike, body: str | None = None) -> FloatArray:
        """Current positions of material points of ``body`` (the only one when None)."""
        if body is None:
            if len(self.members) > 1:
                raise ValueError(f"position_at: name the body ({', '.join(m.name for m in self.members)})")
            body = self.members[0].name
        if body not in self.by_name:
            raise ValueError(f"position_at: unknown body {body!r}; the bodies are {', '.join(self.by_name)}")
        return self.by_name[body].body.position_at(reference_points)

    def held_rows(self, spacing: float = 0.0, lattice: float = 0.0) -> HeldRows:
        """The nodes held or driven exactly (by a :class:`Constraint`), their markers at least
        ``spacing`` apart, retracted by the holds' ``retract`` lattice spacings of ``lattice``: a
        :class:`HeldRows`, false when there are none."""
        return HeldRows(self, spacing, lattice)

    def deviations(self, positions: FloatArray, t: float) -> dict[str, float]:
        """Each held or driven body's largest distance from its target."""
        return {m.name: m.hold.deviation(positions[self.slice(m.name)], t) for m in self.members if m.hold is not None}


def part_shares(mesh, elements: npt.ArrayLike, intorder: int | None = None) -> FloatArray:
    """Each node's share (0 to 1) in the part of ``mesh`` (a :class:`afsi.meshes.SolidMesh`)
    made of ``elements``: the diagonal of the mass matrix over the part's elements over that of
    the whole mesh. A nodal force ``F_A`` is a force density times the node's (lumped) measure,
    so ``share_A F_A`` is the part's portion of it; disjoint parts that cover the mesh have shares
    that add up to one at every node."""
    order = mesh.default_intorder(intorder)
    whole = skfem.Basis(mesh.mesh, mesh.element, intorder=order)
    part = skfem.Basis(mesh.mesh, mesh.element, intorder=order, elements=np.asarray(elements))
    return _mass.assemble(part).diagonal() / _mass.assemble(whole).diagonal()


def hydrodynamic_force(F: FloatArray, positions: FloatArray, about: FloatArray | None = None) -> tuple[FloatArray, FloatArray | None]:
    """The fluid's force on a body whose nodes at ``positions`` ``(n, d)`` spread the nodal forces
    ``F`` ``(n, d)``: ``-sum F`` ``(d,)``; and its moment about the point ``about`` (in 2D the
    scalar ``(1,)`` about the out-of-plane axis, in 3D the vector ``(3,)``), or None."""
    force = -F.sum(axis=0)
    if about is None:
        return force, None
    r = positions - np.asarray(about, dtype=float)
    if F.shape[1] == 2:
        moment = -np.array([float((r[:, 0] * F[:, 1] - r[:, 1] * F[:, 0]).sum())])
    else:
        moment = -np.cross(r, F).sum(axis=0)
    return force, moment


class HeldRows:
    """The nodes of :class:`Bodies` held or driven by a :class:`Constraint`, in the concatenated
    node arrays. Of each held part, the *markers* (``rows``) carry the multiplier: its boundary
    nodes (with ``markers = "volume"`` its other nodes after them: :meth:`Constraint.candidates`),
    thinned to at least ``spacing`` apart, from each other and from the markers of the
    bodies before it (a velocity constraint between points closer than the lattice resolves is
    ill-posed: the forces that meet it differ by combinations the lattice barely feels, and the
    force on the body with them); the other nodes of the part (``pinned``) are set on their
    targets each step (:meth:`pin`) and spread nothing (an elastic body's force there is its
    support's reaction: :meth:`afsi.fsi.ImmersedSolid.unpinned`). Their targets at a time
    (:meth:`target`), the smallest ``tolerance`` asked, and the multipliers (:meth:`multiplier`,
    :meth:`add_multiplier`: kept on each body's :class:`Constraint`, zero off its markers)."""

    def __init__(self, bodies: Bodies, spacing: float = 0.0, lattice: float = 0.0) -> None:
        from scipy.spatial import cKDTree

        self._parts = []
        earlier: list[FloatArray] = []  # the markers chosen so far
        for m, a in zip(bodies.members, bodies.offsets[:-1]):
            h = m.hold
            if not isinstance(h, Constraint):
                continue
            candidates, normals = h.candidates()
            if h.retract and not h.retracted_by:  # a rigid body's boundary nodes moved inward (its reference with them), once
                shift = h.retract * lattice * normals
                h.retracted(candidates, shift)
                m.body.X[candidates] -= shift
                bodies.X[int(a) + candidates] -= shift
            chosen: list[int] = []
            if spacing > 0:  # greedy: each node unless a chosen one (of this body or one before) is nearer
                tree = cKDTree(h.X[candidates])
                taken = np.zeros(candidates.size, bool)
                near = tree.query_ball_point(h.X[candidates], spacing)
                if earlier:
                    others = cKDTree(np.concatenate(earlier))
                    taken_before = np.array([bool(others.query_ball_point(x, spacing)) for x in h.X[candidates]])
                else:
                    taken_before = np.zeros(candidates.size, bool)
                for i in range(candidates.size):
                    if not taken_before[i] and not any(taken[j] for j in near[i]):
                        taken[i] = True
                        chosen.append(i)
                markers = candidates[np.asarray(chosen, int)]
                earlier.append(h.X[markers])
            else:
                markers = candidates
            pinned = np.setdiff1d(h.nodes, markers)
            self._parts.append((h, markers, pinned, int(a)))
        self.rows = np.concatenate([a + k for _, k, _, a in self._parts]) if self._parts else np.zeros(0, int)
        self.pinned = np.concatenate([a + p for _, _, p, a in self._parts]) if self._parts else np.zeros(0, int)
        self.tolerance = min((h.tolerance for h, *_ in self._parts), default=1.0)

    def __bool__(self) -> bool:
        return bool(self._parts)

    def target(self, t: float) -> FloatArray:
        """The markers' target positions ``(k, d)`` at time ``t``."""
        return np.concatenate([h.target(t)[k] for h, k, _, _ in self._parts])

    def pin(self, X: FloatArray, t: float) -> None:
        """Sets the pinned nodes of ``X`` ``(n, d)`` on their targets at ``t``."""
        for h, _, p, a in self._parts:
            X[a + p] = h.target(t)[p]

    def multiplier(self) -> FloatArray:
        """The markers' multipliers ``(k, d)``."""
        return np.concatenate([h.multiplier[k] for h, k, _, _ in self._parts])

    def add_multiplier(self, d: FloatArray) -> None:
        """Adds ``d`` ``(k, d)`` to the markers' multipliers."""
        start = 0
        for h, k, _, _ in self._parts:
            h.multiplier[k] += d[start : start + k.size]
            start += k.size
