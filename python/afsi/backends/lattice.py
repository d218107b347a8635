"""The fluid's box spaces on a lattice split over MPI ranks in slabs: each rank holds and computes
its own part.

:class:`SlabFluidSpaces` gives :class:`afsi.fluid.ProjectionFluid` and the coupling what
:class:`afsi.backends.skfem.BoxFluidSpaces` gives them, with the box cut along its first axis
(x, the slowest lattice axis, so a rank's part is contiguous) into slabs of whole cells, one per
rank. It is the dolfinx back end's fluid for ``mpirun`` (and on one process); the solid stays
dolfinx's.

Layout: a velocity component (a pressure) is this rank's lattice planes ``k c0 .. k c1`` of the
velocity (pressure) lattice in C order, ``c0 .. c1`` its cells along x: the owned planes first,
then, on every rank but the last, the plane it shares with the next rank (a ghost, owned there).
Inputs must be consistent (ghost planes equal to their owners'); every output is.

The operators are the box's tensor-product kernels applied on each rank to its own cells and one
more on each side (:func:`extended_cells`), their input's planes there brought from the
neighbours first: every node of the slab then gets its whole row, formed as on one process (the
whole box's 1D matrices restricted to those planes, the convection kernel with the whole box's
cell lengths and its order of the elements' sums), so that the result does not depend on the
number of ranks, to the bit. The fast diagonalization is the core's
:class:`afsi.core.SlabFastDiagSolver`: the axes across the slab diagonalized on each rank's slab,
one all-to-all transpose so that every rank holds whole lines along x for its share of the
transverse modes, the banded line solves, the transpose back: the same operations on the same
lines and planes as on one process.

The transposes are ``MPI_Alltoallw`` with subarray datatypes (the technique of mpi4py-fft's
``Transfer``). mpi4py-fft itself does not fit: its ``Pencil`` and ``Transfer`` split every axis
into equal blocks (``N // P``, the remainder to the first ranks), while the element kernels need
slab boundaries on cell faces, so the slab's planes are not its blocks.

Communication per step: the transposes (about ``16 m N (P - 1) / P^2`` bytes a rank per solve of
``m`` rows and ``N`` unknowns) and a few lattice planes per neighbour and operator
(:func:`communication_bytes`, the model; :attr:`SlabFluidSpaces.bytes_sent` counts them).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from afsi import core
from afsi.backends.skfem.fluid import FACES, _Axis, _kron_all, face_kinds, mass_gradient_factors

__all__ = ["SlabFluidSpaces", "SlabHelmholtz", "SOLVERS", "communication_bytes", "extended_cells", "split_cells"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

SOLVERS: tuple[str, ...] = ("auto", "fastdiag")
"""Linear-solver strategies of :meth:`SlabFluidSpaces.helmholtz` (``"auto"``: fast diagonalization)."""


def split_cells(cells: int, ranks: int) -> list[int]:
    """The first cell of each rank's slab and the end, ``ranks + 1`` numbers: ``cells`` cells in
    near-equal runs, the larger ones first."""
    if 2 * ranks > cells:
        raise ValueError(f"fluid box: {ranks} MPI ranks need at least {2 * ranks} cells along x (two a rank), got {cells}")
    n, extra = divmod(cells, ranks)
    cuts = [0]
    for r in range(ranks):
        cuts.append(cuts[-1] + n + (1 if r < extra else 0))
    return cuts


def extended_cells(cuts: Sequence[int], rank: int) -> tuple[int, int]:
    """The cells a rank computes its operators on: its own and one more on each side (where
    there is one), started on an even cell (one more below when needed), so that every shared
    node's element sums are formed in the one-process order (the convection kernel adds its
    even cells' contributions first)."""
    lo = max(cuts[rank] - 1, 0)
    lo -= lo % 2
    return lo, min(cuts[rank + 1] + 1, cuts[-1])


def _identity(n: int):
    """The identity as a sparse factor of a Kronecker product (applied as a copy)."""
    import scipy.sparse as sparse

    return sparse.identity(n, format="csr")


def _blocks(n: int, ranks: int) -> list[tuple[int, int]]:
    return [(n * r // ranks, n * (r + 1) // ranks) for r in range(ranks)]


def communication_bytes(cells: Sequence[int], order: int, ranks: int, scheme: str = "chorin", convection: bool = True) -> dict[str, Any]:
    """The bytes each rank sends in one projection step of the fluid on ``cells`` cells (velocity
    order ``order``) split over ``ranks`` slabs (:func:`split_cells`), with ventricle3d's walls
    (no slip on every face, so the velocity's unknowns are ``k n_a - 1`` per axis; the pressure
    pure Neumann, ``n_a + 1``), counted from the decomposition as the code sends them. Returns the
    busiest rank's ``transposes``, ``halos`` and ``total`` and ``per_rank``, each rank's total.

    * transposes: each fast-diagonalization solve of ``m`` rows makes two, in which a rank sends
      the blocks of its free planes times the other ranks' modes (forward) and of the other ranks'
      free planes times its modes (back), ``8 m`` bytes a value: about ``16 m N (P - 1) / P^2`` per
      solve for ``N`` unknowns: the momentum solve (``m = dim``) and the pressure Poisson solve
      (``m = 1``). The correction ``M^-1 G p`` (:meth:`SlabHelmholtz.solve_gradient`) sends its
      pressure planes times the other ranks' blocks of velocity nodes across, and back the other
      ranks' velocity planes times its block (``dim`` rows);
    * halos: before each operator application, the planes of the input that the neighbours'
      extended cells (:func:`extended_cells`) reach into, per row: the mass of the old velocity,
      the convection and the divergence (``dim`` velocity rows each; ``ipcs`` adds one pressure
      row, the old pressure's gradient); after each solve, the plane each rank shares with its
      lower neighbour, per row (``2 dim`` velocity rows, one pressure row).

    Not counted: the reductions of a few numbers, the coupling's Lagrangian arrays (``(m, dim)``
    per interpolation, reduced over the ranks), the body force's mass product (``dim`` velocity
    rows of halo more in a coupled step) and the lifting of driven faces.
    """
    dim, k = len(cells), int(order)
    cuts = split_cells(int(cells[0]), ranks) if ranks > 1 else [0, int(cells[0])]
    size = len(cuts) - 1
    ext = [extended_cells(cuts, r) for r in range(size)]
    vplane = float(np.prod([k * n + 1 for n in cells[1:]]))
    pplane = float(np.prod([n + 1 for n in cells[1:]]))
    vrest = float(np.prod([k * n - 1 for n in cells[2:]])) if dim > 2 else 1.0
    prest = float(np.prod([n + 1 for n in cells[2:]])) if dim > 2 else 1.0
    vacross = float(np.prod([k * n + 1 for n in cells[2:]])) if dim > 2 else 1.0
    nvy = k * int(cells[1]) + 1
    vblocks = _blocks(nvy, size)
    owned_p = [cuts[r + 1] - cuts[r] + (1 if r == size - 1 else 0) for r in range(size)]
    owned_v = [k * (cuts[r + 1] - cuts[r]) + (1 if r == size - 1 else 0) for r in range(size)]

    def free_planes(r: int, kk: int, dirichlet: bool) -> int:
        first, end = kk * cuts[r], kk * cuts[r + 1] + (1 if r == size - 1 else 0)
        if dirichlet:
            first, end = max(first, 1), min(end, kk * cuts[-1])
        return end - first

    def transposes(r: int) -> float:
        out = 0.0
        for kk, dirichlet, m, rest in ((k, True, dim, vrest), (1, False, 1, prest)):
            n1 = kk * int(cells[1]) + (-1 if dirichlet else 1)
            modes = _blocks(n1, size)
            mine = modes[r][1] - modes[r][0]
            nx = sum(free_planes(s, kk, dirichlet) for s in range(size))
            fr = free_planes(r, kk, dirichlet)
            out += 8 * m * rest * (fr * (n1 - mine) + (nx - fr) * mine)
        mine = vblocks[r][1] - vblocks[r][0]
        out += 8 * dim * vacross * (owned_p[r] * (nvy - mine) + (sum(owned_v) - owned_v[r]) * mine)
        return out

    def halos(r: int) -> float:
        vrows = dim * (2 + (1 if convection else 0))
        prows = 1 if scheme == "ipcs" else 0
        planes_v = planes_p = 0
        if r > 0:  # the lower neighbour's cells above its slab, and the shared plane after solves
            planes_v += k * (ext[r - 1][1] - cuts[r])
            planes_p += ext[r - 1][1] - cuts[r]
        if r < size - 1:
            planes_v += k * (cuts[r + 1] - ext[r + 1][0])
            planes_p += cuts[r + 1] - ext[r + 1][0]
        ghosts = 8 * (2 * dim * vplane + pplane) if r > 0 else 0.0
        return 8 * (vrows * planes_v * vplane + prows * planes_p * pplane) + ghosts

    if size == 1:
        return {"transposes": 0.0, "halos": 0.0, "total": 0.0, "per_rank": [0.0]}
    per = [transposes(r) + halos(r) for r in range(size)]
    busiest = int(np.argmax(per))
    t, h = transposes(busiest), halos(busiest)
    return {"transposes": t, "halos": h, "total": t + h, "per_rank": per}


class _Slab:
    """One space's (velocity or pressure) part of the lattice on this rank."""

    def __init__(self, grid: core.Grid, k: int, cuts: list[int], rank: int) -> None:
        self.grid, self.k = grid, k
        size = len(cuts) - 1
        self.rank, self.size = rank, size
        self.shape = tuple(int(n) for n in grid.shape)
        self.plane = int(np.prod(self.shape[1:]))
        self.first = k * cuts[rank]  # global index of the slab's first plane
        self.planes = k * (cuts[rank + 1] - cuts[rank]) + 1
        self.last = rank == size - 1
        self.n = self.planes * self.plane
        self.owned_planes = self.planes if self.last else self.planes - 1
        self.n_owned = self.owned_planes * self.plane
        # every rank's owned planes (the gathered lattice is their concatenation in rank order)
        self.owned_counts = [(k * (cuts[r + 1] - cuts[r]) + (1 if r == size - 1 else 0)) * self.plane for r in range(size)]
        self.owned_range = (self.first, self.first + self.owned_planes)
        # the extended planes (extended_cells) and their halo planes below and above the slab
        ext = [extended_cells(cuts, r) for r in range(size)]
        self.halo = [(k * (cuts[r] - ext[r][0]), k * (ext[r][1] - cuts[r + 1])) for r in range(size)]
        self.ext_planes = k * (ext[rank][1] - ext[rank][0]) + 1

    def points(self) -> FloatArray:
        """Coordinates ``(dim, n)`` of the slab's nodes (the global lattice's)."""
        g = self.grid
        axes = []
        for a, n in enumerate(self.shape):
            i = np.arange(self.first, self.first + self.planes) if a == 0 else np.arange(n)
            x = g.lower[a] + i * g.spacing[a]
            x[i == n - 1] = g.upper[a]
            axes.append(x)
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh])


class _Transpose:
    """The all-to-all between two splits of rows ``(m, n0, n1, rest)`` over the ranks: ``A``,
    each rank's block of ``x_counts[r]`` along axis 1 and all of axis 2, and ``B``, all of axis 1
    and its block ``y_blocks[r]`` of axis 2 (``MPI_Alltoallw`` with subarray datatypes, one set
    per ``m``, built on first use). Counts the bytes this rank sends."""

    def __init__(self, spaces: SlabFluidSpaces, x_counts: Sequence[int], y_blocks: Sequence[tuple[int, int]], rest: int) -> None:
        self.spaces, self.rest = spaces, int(rest)
        self.x_counts = [int(c) for c in x_counts]
        self.x_starts = [int(v) for v in np.concatenate([[0], np.cumsum(self.x_counts)[:-1]])]
        self.y_blocks = [(int(a), int(b)) for a, b in y_blocks]
        self.rank = 0 if spaces.comm is None else spaces.comm.rank
        self.n0, self.n1 = sum(self.x_counts), self.y_blocks[-1][1]
        self._types: dict[int, Any] = {}

    def shapes(self, m: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
        r = self.rank
        y0, y1 = self.y_blocks[r]
        return (m, self.x_counts[r], self.n1, self.rest), (m, self.n0, y1 - y0, self.rest)

    def _spec(self, m: int):
        if m not in self._types:
            from mpi4py import MPI

            r, rest = self.rank, self.rest
            a_sizes, b_sizes = self.shapes(m)
            nx, (y0, y1) = self.x_counts[r], self.y_blocks[r]
            send, recv = [], []
            for (ys0, ys1), xs0, nxs in zip(self.y_blocks, self.x_starts, self.x_counts):
                a_sub, b_sub = [m, nx, ys1 - ys0, rest], [m, nxs, y1 - y0, rest]
                send.append(MPI.DOUBLE.Create_subarray(list(a_sizes), a_sub, [0, 0, ys0, 0]).Commit() if min(a_sub) > 0 else None)
                recv.append(MPI.DOUBLE.Create_subarray(list(b_sizes), b_sub, [0, xs0, 0, 0]).Commit() if min(b_sub) > 0 else None)

            def spec(types):
                return [1 if t is not None else 0 for t in types], [0] * len(types), [t if t is not None else MPI.DOUBLE for t in types]

            # the bytes this rank sends to the others (A to B; B to A)
            out = sum(8 * m * nx * (ys1 - ys0) * rest for s, (ys0, ys1) in enumerate(self.y_blocks) if s != r)
            back = sum(8 * m * nxs * (y1 - y0) * rest for s, nxs in enumerate(self.x_counts) if s != r)
            self._types[m] = (spec(send), spec(recv), out, back)
        return self._types[m]

    def forward(self, a: FloatArray, m: int) -> FloatArray:
        """``A`` rows to ``B`` rows (a new array)."""
        (sc, sd, st), (rc, rd, rt), out, _ = self._spec(m)
        b = np.empty(self.shapes(m)[1])
        self.spaces.bytes_sent["transposes"] += out
        self.spaces.comm.Alltoallw([np.ascontiguousarray(a), sc, sd, st], [b, rc, rd, rt])
        return b

    def backward(self, b: FloatArray, m: int, out: FloatArray | None = None) -> FloatArray:
        """``B`` rows to ``A`` rows (into ``out`` when given)."""
        (sc, sd, st), (rc, rd, rt), _, back = self._spec(m)
        a = np.empty(self.shapes(m)[0]) if out is None else out
        self.spaces.bytes_sent["transposes"] += back
        self.spaces.comm.Alltoallw([np.ascontiguousarray(b), rc, rd, rt], [a, sc, sd, st])
        return a


class SlabHelmholtz:
    """Solves ``(alpha M + beta K) x = b`` on the DoFs off the Dirichlet faces, ``x = g`` on them,
    on a slab-split lattice (built by :meth:`SlabFluidSpaces.helmholtz`)."""

    def __init__(self, spaces: SlabFluidSpaces, space: str, alpha: float, beta: float, dirichlet_faces: Sequence[str], lift: bool, pin: bool) -> None:
        self.spaces, self.space, self.alpha, self.beta, self.lift = spaces, space, float(alpha), float(beta), bool(lift)
        sl = spaces._slab(space)
        self._sl = sl
        faces = list(dirichlet_faces)
        dim = spaces.dim
        kinds = [face_kinds(faces, ax) for ax in "xyz"[:dim]]
        self._kinds, self._faces = kinds, faces
        self._lift: Any = None  # the Dirichlet faces' columns of the operator, built on first use
        self.D = np.unique(np.concatenate([spaces.face_dofs(f, space) for f in faces])) if faces else np.zeros(0, np.int64)
        self.pin = bool(pin)
        # the unknowns across x (axis 1's) split in blocks, for the lines of each rank
        n1 = sl.shape[1] - sum(k == "dirichlet" for k in kinds[1])
        modes = _blocks(n1, sl.size)
        self.fd = core.SlabFastDiagSolver(sl.grid, kinds, alpha, beta, sl.owned_range, modes[sl.rank])
        nf = self.fd.unknowns_per_axis
        comm = spaces.comm
        mine = self.fd.free_planes
        xfree = comm.allgather(mine) if comm is not None and sl.size > 1 else [mine]
        self._transpose = _Transpose(spaces, [f1 - f0 for f0, f1 in xfree], modes, int(np.prod(nf[2:])) if len(nf) > 2 else 1)
        self._mass_gradient: Any = None

    def _solve_owned(self, rhs: FloatArray) -> FloatArray:
        """Rows ``(m, n_owned)`` of the right-hand side to the rows of the solution (owned)."""
        m = rhs.shape[0]
        t = self.fd.forward(rhs)
        if self._sl.size == 1:
            return self.fd.backward(self.fd.lines(t))
        lines = self.fd.lines(self._transpose.forward(t, m).reshape(m, -1))
        self._transpose.backward(lines, m, out=t)
        return self.fd.backward(t)

    def solve_gradient(self, p: FloatArray) -> FloatArray:
        """``solve(spaces.gradient(p))`` for a velocity mass solver (``beta = 0``), as scikit-fem's
        (its module notes): ``M^-1 G_c`` is the Kronecker product of dense 1D factors
        ``M_a^-1 G_a``, applied to this rank's pressure planes across x, then, after a transpose
        to whole lines along x, along x, and transposed back to the velocity slab."""
        sp_ = self.spaces
        if self.space != "velocity" or self.beta != 0.0:
            return self.solve(sp_.gradient(p))
        dim, sv, sq = sp_.dim, sp_._v, sp_._q
        if self._mass_gradient is None:
            factors = mass_gradient_factors(sp_._axes, self._kinds, self.alpha)
            nq = sq.owned_planes
            across = [core.KronOperator([_identity(nq)] + [factors[a][0 if a == c else 1] for a in range(1, dim)]) for c in range(dim)]
            rest = int(np.prod(sv.shape[2:])) if dim > 2 else 1
            nvy = sv.shape[1]
            y0, y1 = _blocks(nvy, sv.size)[sv.rank]
            along_x = [core.KronOperator([factors[0][0 if c == 0 else 1], _identity((y1 - y0) * rest)]) for c in range(dim)]
            to_lines = _Transpose(sp_, [c // sq.plane for c in sq.owned_counts], _blocks(nvy, sv.size), rest)
            to_slabs = _Transpose(sp_, [c // sv.plane for c in sv.owned_counts], _blocks(nvy, sv.size), rest)
            self._mass_gradient = (across, along_x, to_lines, to_slabs)
        across, along_x, to_lines, to_slabs = self._mass_gradient
        p = np.asarray(p, dtype=float)
        owned = np.ascontiguousarray(p[: sq.n_owned])
        mid = np.stack([op.apply(owned) for op in across])  # (dim, pressure planes, velocity across)
        lines = to_lines.forward(mid, dim) if sv.size > 1 else mid.reshape(to_lines.shapes(dim)[1])
        done = np.stack([along_x[c].apply(lines[c].reshape(-1)) for c in range(dim)])
        x = np.empty((dim, sv.n))
        if sv.size > 1:
            to_slabs_out = to_slabs.backward(done.reshape(to_slabs.shapes(dim)[1]), dim)
            x[:, : sv.n_owned] = to_slabs_out.reshape(dim, -1)
        else:
            x[:, : sv.n_owned] = done.reshape(dim, -1)
        return sp_._ghosts(x, sv)

    def solve(self, b: FloatArray, g: FloatArray | None = None) -> FloatArray:
        """``b``: local load vector ``(n,)`` or rows ``(m, n)`` (consistent; ignored on the
        Dirichlet DoFs); ``g``: the Dirichlet values, same shape (or None: 0). Collective."""
        sp_, sl = self.spaces, self._sl
        bb = np.asarray(b, dtype=float)
        one = bb.ndim == 1
        bb = bb.reshape(1, -1) if one else bb
        if bb.shape[1] != sl.n:
            raise ValueError(f"b must have shape ({sl.n},) or (m, {sl.n}), got shape {np.shape(b)}")
        gg = None if g is None else np.asarray(g, dtype=float).reshape(bb.shape)
        rhs = bb
        if gg is not None and self.lift and sp_._any(gg[:, self.D]):
            if self._lift is None:
                self._lift = sp_._lift_columns(self.space, self.alpha, self.beta, self._faces)
            cols, d_ext = self._lift
            gD = np.zeros_like(gg)
            gD[:, self.D] = gg[:, self.D]
            rhs = bb - (cols @ sp_._extend(gD, sl)[:, d_ext].T).T
        x = np.empty_like(bb)
        x[:, : sl.n_owned] = self._solve_owned(np.ascontiguousarray(rhs[:, : sl.n_owned]))
        sp_._ghosts(x, sl)
        if gg is not None:
            x[:, self.D] = gg[:, self.D]
        return x[0] if one else x


class SlabFluidSpaces:
    """Spaces and operators of the fluid on the box ``[lower, upper]`` with ``cells`` cells per
    axis, velocity order ``order``, on a lattice split in slabs along x over ``comm`` (an mpi4py
    communicator; ``None``: one process). Vectors are this rank's slab (module notes)."""

    SOLVERS = SOLVERS
    AUTO_SOLVER = "fastdiag"
    OTHER_SOLVERS = "PETSc's cg, amg and direct are the assembled fluid's: fluid.kernels = \"assembled\""
    kernels = "lattice"

    def __init__(self, lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], order: int = 2, comm: Any | None = None) -> None:
        dim = len(cells)
        if dim not in (2, 3) or len(lower) != dim or len(upper) != dim:
            raise ValueError(f"fluid box: lower, upper and cells must all have length 2 or 3, got {lower}, {upper}, {cells}")
        if order not in (1, 2):
            raise ValueError(f"fluid box: velocity order must be 1 or 2, got {order}")
        self.dim, self.order = dim, int(order)
        self.lower = tuple(float(v) for v in lower)
        self.upper = tuple(float(v) for v in upper)
        self.cells = tuple(int(n) for n in cells)
        self.comm: Any = comm  # an mpi4py communicator (used only when there are several ranks)
        size = 1 if comm is None else comm.size
        rank = 0 if comm is None else comm.rank
        self.cuts = split_cells(self.cells[0], size)
        self.velocity_grid = core.Grid(self.lower, self.upper, self.cells, order)
        self.pressure_grid = core.Grid(self.lower, self.upper, self.cells, 1)
        self._v = _Slab(self.velocity_grid, order, self.cuts, rank)
        self._q = _Slab(self.pressure_grid, 1, self.cuts, rank)
        hx = (self.upper[0] - self.lower[0]) / self.cells[0]
        self._ext = extended_cells(self.cuts, rank)
        self._kron: dict[str, list[core.KronOperator]] = {}
        self.n_velocity, self.n_owned_velocity = self._v.n, self._v.n_owned
        self.n_pressure, self.n_owned_pressure = self._q.n, self._q.n_owned
        self.velocity_points: FloatArray = self._v.points()
        self.pressure_points: FloatArray = self._q.points()
        self._face_dofs: dict[tuple[str, str], IntArray] = {}
        self.bytes_sent = {"transposes": 0, "halos": 0}  # by this rank, counted as it sends
        self._slab_x = [
            (self.lower[0] + self.cuts[r] * hx, self.upper[0] if r == size - 1 else self.lower[0] + self.cuts[r + 1] * hx) for r in range(size)
        ]

    # -- layout ---------------------------------------------------------------------------------

    @property
    def faces(self) -> tuple[str, ...]:
        return FACES[: 2 * self.dim]

    def _slab(self, space: str) -> _Slab:
        if space == "velocity":
            return self._v
        if space == "pressure":
            return self._q
        raise ValueError(f"unknown space {space!r}; valid: velocity, pressure")

    def face_dofs(self, face: str, space: str = "velocity") -> IntArray:
        """Local indices (sorted) of this rank's velocity (or ``"pressure"``) DoFs on one face."""
        if face not in self.faces:
            raise ValueError(f"unknown face {face!r}; valid faces: {', '.join(self.faces)}")
        key = (face, space)
        if key not in self._face_dofs:
            sl = self._slab(space)
            a = "xyz".index(face[0])
            local_shape = (sl.planes,) + sl.shape[1:]
            idx = np.arange(sl.n).reshape(local_shape)
            if a == 0:
                mine = (face == "x-" and sl.rank == 0) or (face == "x+" and sl.last)
                dofs = np.take(idx, 0 if face == "x-" else sl.planes - 1, axis=0).ravel() if mine else np.zeros(0, np.int64)
            else:
                dofs = np.take(idx, 0 if face[1] == "-" else sl.shape[a] - 1, axis=a).ravel()
            dofs = np.sort(np.ascontiguousarray(dofs, dtype=np.int64))
            dofs.flags.writeable = False
            self._face_dofs[key] = dofs
        return self._face_dofs[key]

    # -- the shared planes ------------------------------------------------------------------------

    def _neighbours(self) -> tuple[int | None, int | None]:
        sl = self._v
        return (sl.rank - 1 if sl.rank > 0 else None), (sl.rank + 1 if not sl.last else None)

    def _extend(self, x: FloatArray, sl: _Slab) -> FloatArray:
        """Rows ``(..., n)`` of this rank's slab as rows ``(m, ext_planes * plane)`` of its
        extended planes, the halo planes from the neighbours (collective between neighbours)."""
        x = np.asarray(x, dtype=float)
        rows = x.reshape(-1, sl.planes, sl.plane)
        m = rows.shape[0]
        below, above = sl.halo[sl.rank]
        ext = np.empty((m, sl.ext_planes, sl.plane))
        ext[:, below : below + sl.planes] = rows
        if sl.size > 1:
            from mpi4py import MPI

            lower, upper = self._neighbours()
            reqs, sends = [], []
            bottom, top = np.empty((m, below, sl.plane)), np.empty((m, above, sl.plane))
            if lower is not None:  # the lower rank's planes above its slab: ours after the shared one
                sends.append(np.ascontiguousarray(rows[:, 1 : 1 + sl.halo[lower][1]]))
                reqs += [self.comm.Isend(sends[-1], dest=lower, tag=21), self.comm.Irecv(bottom, source=lower, tag=22)]
            if upper is not None:  # the upper rank's planes below its slab: ours before the shared one
                n_up = sl.halo[upper][0]
                sends.append(np.ascontiguousarray(rows[:, sl.planes - 1 - n_up : sl.planes - 1]))
                reqs += [self.comm.Isend(sends[-1], dest=upper, tag=22), self.comm.Irecv(top, source=upper, tag=21)]
            MPI.Request.Waitall(reqs)
            ext[:, :below] = bottom
            ext[:, below + sl.planes :] = top
            self.bytes_sent["halos"] += sum(a.nbytes for a in sends)
        return ext.reshape(m, -1)

    def _restrict(self, y: FloatArray, sl: _Slab, one: bool) -> FloatArray:
        """The slab's planes of rows ``(m, ext_planes * plane)`` of extended planes."""
        below = sl.halo[sl.rank][0]
        out = np.ascontiguousarray(y.reshape(y.shape[0], sl.ext_planes, sl.plane)[:, below : below + sl.planes].reshape(y.shape[0], -1))
        return out[0] if one else out

    def _ghosts(self, x: FloatArray, sl: _Slab) -> FloatArray:
        """Sets the ghost plane to its owner's values (in place; ``x`` rows ``(..., n)``)."""
        if sl.size == 1:
            return x
        from mpi4py import MPI

        lower, upper = self._neighbours()
        v = x.reshape(-1, sl.planes, sl.plane)
        reqs = []
        send = np.ascontiguousarray(v[:, 0])
        got = np.empty_like(send)
        if lower is not None:
            reqs.append(self.comm.Isend(send, dest=lower, tag=13))
        if upper is not None:
            reqs.append(self.comm.Irecv(got, source=upper, tag=13))
        MPI.Request.Waitall(reqs)
        self.bytes_sent["halos"] += send.nbytes if lower is not None else 0
        if upper is not None:
            v[:, -1] = got
        return x

    # -- operators (local consistent arrays in and out) ------------------------------------------

    @functools.cached_property
    def _axes(self) -> list:
        """The whole box's 1D matrices (scikit-fem, lattice order) of each axis."""
        return [_Axis(lo, hi, n, self.order) for lo, hi, n in zip(self.lower, self.upper, self.cells)]

    def _operators(self, name: str) -> list[core.KronOperator]:
        """The Kronecker products of ``name`` on the extended planes: the whole box's 1D matrices,
        those along x restricted to the extended planes, so that each row of the slab is the
        whole box's row, its terms in the same order (the one-process result, to the bit)."""
        if name not in self._kron:
            k, (e0, e1) = self.order, self._ext
            vx, px = slice(k * e0, k * e1 + 1), slice(e0, e1 + 1)
            ax = self._axes

            def x(m, rows, cols):
                return m.tocsr()[rows][:, cols]

            def factors(make):
                return [make(a, b == 0) for b, a in enumerate(ax)]

            K = core.KronOperator
            dim = self.dim
            if name == "mass":
                ops = [K(factors(lambda a, first: x(a.Mv, vx, vx) if first else a.Mv))]
            elif name == "pressure_mass":
                ops = [K(factors(lambda a, first: x(a.Mp, px, px) if first else a.Mp))]
            elif name == "stiffness":
                ops = [
                    K([(x(a.Kv if b == c else a.Mv, vx, vx) if b == 0 else (a.Kv if b == c else a.Mv)) for b, a in enumerate(ax)]) for c in range(dim)
                ]
            elif name == "divergence":
                ops = [K([(x(a.D if b == c else a.N, px, vx) if b == 0 else (a.D if b == c else a.N)) for b, a in enumerate(ax)]) for c in range(dim)]
            else:  # gradient
                ops = [
                    K([(x(-a.D.T if b == c else a.N.T, vx, px) if b == 0 else (-a.D.T if b == c else a.N.T)) for b, a in enumerate(ax)])
                    for c in range(dim)
                ]
            self._kron[name] = ops
        return self._kron[name]

    def _apply(self, name: str, x: FloatArray, src: _Slab, dst: _Slab) -> FloatArray:
        x = np.asarray(x, dtype=float)
        one = x.ndim == 1
        ext = self._extend(x, src)
        ops = self._operators(name)
        out = ops[0].apply(ext)
        for op in ops[1:]:
            out += op.apply(ext)
        return self._restrict(out, dst, one)

    def mass(self, u: FloatArray) -> FloatArray:
        """Velocity mass ``(u, v)`` of ``(n_velocity,)`` or of each row of ``(m, n_velocity)``."""
        return self._apply("mass", u, self._v, self._v)

    def pressure_mass(self, p: FloatArray) -> FloatArray:
        return self._apply("pressure_mass", p, self._q, self._q)

    def stiffness(self, u: FloatArray) -> FloatArray:
        return self._apply("stiffness", u, self._v, self._v)

    def divergence(self, u: FloatArray) -> FloatArray:
        """``(div u, q_i)`` of a velocity field ``(dim, n_velocity)``: ``(n_pressure,)``."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.dim, self.n_velocity):
            raise ValueError(f"u must have shape {(self.dim, self.n_velocity)}, got {u.shape}")
        ext = self._extend(u, self._v)
        ops = self._operators("divergence")
        out = ops[0].apply(ext[0])
        for c, op in enumerate(ops[1:], start=1):
            out += op.apply(ext[c])
        return self._restrict(out[None], self._q, True)

    def gradient(self, p: FloatArray) -> FloatArray:
        """``-(p, d v_i / d x_c)`` per component: ``(dim, n_velocity)``."""
        p = np.asarray(p, dtype=float)
        if p.shape != (self.n_pressure,):
            raise ValueError(f"p must have shape ({self.n_pressure},), got {p.shape}")
        ext = self._extend(p, self._q)[0]
        return self._restrict(np.stack([op.apply(ext) for op in self._operators("gradient")]), self._v, False)

    @functools.cached_property
    def _convection_grid(self) -> core.Grid:
        """The extended cells as a grid (its cell lengths passed to the kernel as the whole box's)."""
        e0, e1 = self._ext
        h = (self.upper[0] - self.lower[0]) / self.cells[0]
        lo = self.lower[0] + e0 * h
        hi = self.upper[0] if e1 == self.cells[0] else self.lower[0] + e1 * h
        return core.Grid((lo,) + self.lower[1:], (hi,) + self.upper[1:], (e1 - e0,) + self.cells[1:], self.order)

    @functools.cached_property
    def _cell_lengths(self) -> list[float]:
        """The whole box's cell lengths as the convection kernel computes them."""
        return [(hi - lo) / n for lo, hi, n in zip(self.lower, self.upper, self.cells)]

    def _convect(self, w: FloatArray, u: FloatArray, skew: bool) -> FloatArray:
        shape = (self.dim, self.n_velocity)
        if np.shape(w) != shape or np.shape(u) != shape:
            raise ValueError(f"w and u must have shape {shape}, got {np.shape(w)} and {np.shape(u)}")
        W = self._extend(w, self._v)
        U = W if u is w else self._extend(u, self._v)
        return self._restrict(core.convection(self._convection_grid, W, U, skew=skew, cell=self._cell_lengths), self._v, False)

    def convection(self, w: FloatArray, u: FloatArray) -> FloatArray:
        """Load vectors ``((w . grad) u_c, v_i)`` for each component c: ``(dim, n_velocity)``."""
        return self._convect(w, u, skew=False)

    def skew_convection(self, w: FloatArray, u: FloatArray) -> FloatArray:
        """The skew-symmetric convection load (as :meth:`BoxFluidSpaces.skew_convection`)."""
        return self._convect(w, u, skew=True)

    def _lift_columns(self, space: str, alpha: float, beta: float, faces: Sequence[str]):
        """The slab's rows of the columns of ``alpha M + beta K`` at the Dirichlet faces' nodes of
        the extended planes (sparse, built face by face from the 1D matrices, never the whole
        operator) and those nodes' indices in the extended planes: ``b - A[:, D] g_D`` lifts
        Dirichlet data, each row as on one process."""
        import scipy.sparse as sparse

        v = space == "velocity"
        sl = self._slab(space)
        k, (e0, e1) = (self.order if v else 1), self._ext
        w = slice(k * e0, k * e1 + 1)
        M = [(a.Mv if v else a.Mp).tocsr() for a in self._axes]
        K = [(a.Kv if v else a.Kp).tocsr() for a in self._axes]
        M[0], K[0] = M[0][w][:, w], K[0][w][:, w]
        shape = (sl.ext_planes,) + sl.shape[1:]
        n_ext = int(np.prod(shape))
        idx = np.arange(n_ext).reshape(shape)
        blocks, ids = [], []
        for face in faces:
            a = "xyz".index(face[0])
            if a == 0:
                if face == "x-" and e0 != 0 or face == "x+" and e1 != self.cells[0]:
                    continue  # the face is not in this rank's extended planes
                j = 0 if face == "x-" else shape[0] - 1
            else:
                j = 0 if face[1] == "-" else shape[a] - 1
            cols = [m[:, [j]] if b == a else m for b, m in enumerate(M)]
            kcols = [kk[:, [j]] if b == a else kk for b, kk in enumerate(K)]
            blk = alpha * _kron_all(cols) if alpha else sparse.csr_matrix((n_ext, int(np.prod([c.shape[1] for c in cols]))))
            if beta:
                for c in range(self.dim):
                    blk = blk + beta * _kron_all([kcols[b] if b == c else cols[b] for b in range(self.dim)])
            blocks.append(blk.tocsc())
            ids.append(np.take(idx, j, axis=a).ravel())
        below = sl.halo[sl.rank][0]
        rows = slice(below * sl.plane, (below + sl.planes) * sl.plane)
        if not blocks:
            return sparse.csr_matrix((rows.stop - rows.start, 0)), np.zeros(0, np.int64)
        d_ext, first = np.unique(np.concatenate(ids), return_index=True)
        return sparse.hstack(blocks, format="csc")[:, first].tocsr()[rows], d_ext

    # -- solvers --------------------------------------------------------------------------------

    def helmholtz(
        self, space: str, alpha: float, beta: float, dirichlet_faces: Sequence[str], strategy: str, lift: bool, pin: bool = False
    ) -> SlabHelmholtz:
        """A solver of ``(alpha M + beta K) x = b`` on the velocity (or ``"pressure"``) DoFs off
        the ``dirichlet_faces``, ``x = g`` on them: exact, by fast diagonalization on the split
        lattice (``strategy`` ``"fastdiag"`` or ``"auto"``). ``pin``: the pure Neumann operator's
        solution has zero mean (the fast diagonalization's pseudo-inverse)."""
        if strategy not in SOLVERS:
            raise ValueError(f"unknown solver {strategy!r}; the distributed lattice solves by fast diagonalization ({', '.join(SOLVERS)})")
        return SlabHelmholtz(self, space, alpha, beta, dirichlet_faces, lift, pin)

    # -- global reductions ----------------------------------------------------------------------

    def _owned(self, x: FloatArray) -> FloatArray:
        x = np.asarray(x)
        n = x.shape[-1]
        if n not in (self.n_velocity, self.n_pressure):
            raise ValueError(f"expected arrays over {self.n_velocity} velocity or {self.n_pressure} pressure DoFs, got shape {x.shape}")
        return x[..., : (self._v if n == self.n_velocity else self._q).n_owned]

    def _allreduce(self, value, op: str):
        if self.comm is None or self.comm.size == 1:
            return value
        from mpi4py import MPI

        return self.comm.allreduce(value, op={"sum": MPI.SUM, "max": MPI.MAX, "or": MPI.LOR, "and": MPI.LAND}[op])

    def _any(self, x: FloatArray) -> bool:
        return bool(self._allreduce(bool(np.any(x)), "or"))

    def max_abs(self, x: FloatArray) -> float:
        """The global ``max |x|`` over the owned entries (NaN when a value is NaN)."""
        o = self._owned(x)
        mine = core.max_abs(np.ascontiguousarray(o)) if o.size else 0.0
        if self.comm is None or self.comm.size == 1:
            return mine
        values = self.comm.allgather(mine)
        return float("nan") if any(np.isnan(values)) else float(max(values))

    def all_finite(self, x: FloatArray) -> bool:
        return bool(self._allreduce(bool(np.isfinite(x).all()), "and"))

    def inner(self, x: FloatArray, y: FloatArray) -> float:
        """The global ``sum x * y`` over the owned entries, e.g. ``inner(u, mass(u))``."""
        return float(self._allreduce(float(np.sum(self._owned(x) * self._owned(y))), "sum"))

    # -- point evaluation -----------------------------------------------------------------------

    def evaluate(self, u: FloatArray, points: FloatArray) -> FloatArray:
        """The velocity field ``u`` ``(dim, n_velocity)`` at ``points`` ``(n, dim)`` (the same on
        every rank), the Q_k interpolant: ``(n, dim)`` on every rank (each point evaluated by the
        lowest rank whose slab holds it)."""
        u = np.asarray(u, dtype=float)
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise ValueError(f"points must have shape (n, {self.dim}), got shape {pts.shape}")
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        outside = np.flatnonzero(~np.all((pts >= lo) & (pts <= hi), axis=1))
        if outside.size:
            i = int(outside[0])
            raise ValueError(f"point {i} at {tuple(pts[i])} is outside the fluid box")
        owner = np.searchsorted([b for _, b in self._slab_x[:-1]], pts[:, 0], side="left") if len(self._slab_x) > 1 else np.zeros(len(pts), int)
        rank = 0 if self.comm is None else self.comm.rank
        mine = np.flatnonzero(owner == rank)
        out = np.zeros((pts.shape[0], self.dim))
        if mine.size:
            c = (self.cuts[rank], self.cuts[rank + 1])
            out[mine] = _interpolate(self.lower, self.upper, self.cells, self.order, u, pts[mine], c, self._v.planes)
        if self.comm is not None and self.comm.size > 1:
            from mpi4py import MPI

            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

    # -- lattice order (output, checkpoints) ----------------------------------------------------

    def to_lattice(self, x: FloatArray, space: str = "velocity", root: int | None = None) -> FloatArray:
        """Local rows ``(m, n)`` (or one ``(n,)``) as the global lattice-order rows, the same on
        every rank (collective): the ranks' owned planes one after the other. With ``root``, on
        that rank only (the others get rows of no entries and never hold the whole lattice)."""
        sl = self._slab(space)
        xx = np.asarray(x, dtype=float)
        one = xx.ndim == 1
        xx = xx.reshape(1, -1) if one else xx
        if sl.size == 1:
            out = np.array(xx)
        elif root is not None and self.comm.rank != root:
            for r in range(xx.shape[0]):
                self.comm.Gatherv(np.ascontiguousarray(xx[r, : sl.n_owned]), None, root=root)
            out = np.empty((xx.shape[0], 0))
        else:
            out = np.empty((xx.shape[0], sl.grid.num_nodes))
            for r in range(xx.shape[0]):
                mine = np.ascontiguousarray(xx[r, : sl.n_owned])
                if root is None:
                    self.comm.Allgatherv(mine, [out[r], sl.owned_counts])
                else:
                    self.comm.Gatherv(mine, [out[r], sl.owned_counts], root=root)
        return out[0] if one else out

    def from_lattice(self, x: FloatArray, space: str = "velocity") -> FloatArray:
        """Global lattice-order rows as this rank's local rows."""
        sl = self._slab(space)
        xx = np.asarray(x, dtype=float)
        a = sl.first * sl.plane
        return np.array(xx[..., a : a + sl.n])

    # -- coupling -------------------------------------------------------------------------------

    def coupling(self, kernel: str = "ib4", load: str = "mass"):
        """The immersed-boundary coupling with the Lagrangian points on this rank's slab."""
        from afsi.coupling import DistributedIBInterpolation

        owned = np.arange(self.n_velocity) < self.n_owned_velocity
        return DistributedIBInterpolation(self.velocity_grid, kernel, self.velocity_points.T, owned, comm=self.comm, mass=self.mass, load=load)


def _lagrange_1d(s: FloatArray, k: int) -> list[FloatArray]:
    """The 1D Lagrange basis of order ``k`` on ``[0, 1]`` (equidistant nodes) at ``s``."""
    if k == 1:
        return [1.0 - s, s]
    return [2.0 * (s - 0.5) * (s - 1.0), -4.0 * s * (s - 1.0), 2.0 * s * (s - 0.5)]


def _interpolate(
    lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], k: int, u: FloatArray, pts: FloatArray, slab: tuple[int, int], planes: int
) -> FloatArray:
    """The Q_k interpolant at ``pts`` ``(n, dim)`` of the rows ``u`` ``(dim, n)`` over the
    lattice planes of the cells ``slab = (c0, c1)`` along x (``planes`` of them) of the box
    ``[lower, upper]`` with ``cells`` cells, each point in the slab's cell that holds it: the
    box's arithmetic, whatever the slab."""
    dim = len(cells)
    local = [planes] + [k * int(n) + 1 for n in cells[1:]]
    counts = np.asarray(cells)
    lo, hi = np.asarray(lower), np.asarray(upper)
    t = (pts - lo) / (hi - lo) * counts
    cell = np.clip(np.floor(t).astype(np.int64), 0, counts - 1)
    cell[:, 0] = np.clip(cell[:, 0], slab[0], slab[1] - 1)
    s = t - cell
    basis = [_lagrange_1d(s[:, a], k) for a in range(dim)]
    out = np.zeros((pts.shape[0], u.shape[0]))
    for combo in np.ndindex(*(k + 1,) * dim):
        w = np.ones(pts.shape[0])
        idx = np.zeros(pts.shape[0], np.int64)
        for a, j in enumerate(combo):
            w = w * basis[a][j]
            idx = idx * local[a] + (cell[:, a] - (slab[0] if a == 0 else 0)) * k + j
        out += w[:, None] * u[:, idx].T
    return out
