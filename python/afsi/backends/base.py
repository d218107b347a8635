"""What a finite-element back end supplies, as typed Protocols, and the registry of back ends by name.

A back end supplies two things; everything else (the projection schemes, the solid model, the
coupling, the run layer) is written once against them:

* :class:`FluidSpaces`: the fluid's spaces on the structured box, its discrete operators and
  solvers, the coupling to Lagrangian points, and the global reductions of its (possibly
  distributed) vectors;
* :class:`SolidAssembler`: the solid's force, tangent, energy and volume on its own spaces.

:data:`BACKENDS` maps a back end's name (the scene's ``backend`` key, ``afsi run --backend``) to a
:class:`Backend` whose factories import the back end only when it is used: the dolfinx back end
is never imported by a scikit-fem run. This registry is the one place where back ends are told
apart by name.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from afsi.errors import SceneError

__all__ = ["BACKENDS", "DEFAULT", "Backend", "FluidSpaces", "SolidAssembler", "get", "mpi_size_from_environment", "register"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@runtime_checkable
class FluidSpaces(Protocol):
    """The fluid's spaces on the box: what :class:`afsi.fluid.ProjectionFluid`,
    :class:`afsi.fsi.ImmersedSolid` and the run layer call.

    Velocity fields are arrays ``(dim, n_velocity)`` of this process's DoFs, pressures
    ``(n_pressure,)``; on a distributed back end these are local arrays with consistent ghosts,
    and the reductions (:meth:`max_abs`, :meth:`all_finite`, :meth:`inner`) are global.
    """

    dim: int
    order: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    cells: tuple[int, ...]
    n_velocity: int
    n_pressure: int
    SOLVERS: tuple[str, ...]
    AUTO_SOLVER: str
    comm: Any  # an mpi4py communicator, or None when serial

    @property
    def velocity_grid(self) -> Any: ...  # afsi.core.Grid: the global velocity lattice

    @property
    def pressure_grid(self) -> Any: ...  # afsi.core.Grid: the global pressure lattice

    @property
    def velocity_points(self) -> FloatArray: ...  # (dim, n_velocity): this process's DoF points

    @property
    def pressure_points(self) -> FloatArray: ...  # (dim, n_pressure)

    @property
    def faces(self) -> tuple[str, ...]: ...

    def face_dofs(self, face: str, space: str = "velocity") -> IntArray: ...

    def mass(self, u: FloatArray) -> FloatArray: ...

    def pressure_mass(self, p: FloatArray) -> FloatArray: ...

    def divergence(self, u: FloatArray) -> FloatArray: ...

    def gradient(self, p: FloatArray) -> FloatArray: ...

    def convection(self, w: FloatArray, u: FloatArray) -> FloatArray: ...

    def skew_convection(self, w: FloatArray, u: FloatArray) -> FloatArray: ...

    def helmholtz(self, space: str, alpha: float, beta: float, dirichlet_faces: Sequence[str], strategy: str, lift: bool, pin: bool = False) -> Any:
        """A solver of ``(alpha M + beta K) x = b`` with Dirichlet values ``g`` on ``dirichlet_faces``:
        an object with ``solve(b, g=None)``; optionally ``solve_gradient(p)``, the same as
        ``solve(gradient(p))`` in one operator (the projection's velocity correction)."""
        ...

    def coupling(self, kernel: str, load: str = "mass") -> Any:
        """The immersed-boundary coupling of this back end's velocity lattice (``fluid_to_solid``,
        ``solid_to_fluid``, ``set_points``; :mod:`afsi.coupling`), its load vector of the kind
        ``load`` (:data:`afsi.coupling.LOADS`)."""
        ...

    def evaluate(self, u: FloatArray, points: FloatArray) -> FloatArray: ...

    def max_abs(self, x: FloatArray) -> float: ...

    def all_finite(self, x: FloatArray) -> bool: ...

    def inner(self, x: FloatArray, y: FloatArray) -> float: ...

    def to_lattice(self, x: FloatArray, space: str = "velocity", root: int | None = None) -> FloatArray:
        """The global lattice-order rows of local rows ``x``, on every rank (collective), or, with
        ``root``, on that rank alone (the others get rows of no entries): outputs and checkpoints
        gather to the rank that writes them, so the others never hold the whole lattice."""
        ...

    def from_lattice(self, x: FloatArray, space: str = "velocity") -> FloatArray: ...


@runtime_checkable
class SolidAssembler(Protocol):
    """The solid's assembly on a back end's own spaces: what :class:`afsi.solid.Solid` calls.

    :class:`afsi.solid.Solid` checks the arguments and holds the model (loads, Newton's method
    with its line search, probes); it builds its assembler once as
    ``assembler(mesh, material, scalar=, intorder=, fibres=, fibres_q=, tethers=, pressures=,
    clamped=, volumetric=, comm=, penalty=, active=)``: ``scalar`` is scikit-fem's scalar basis (the node order of
    every back end), ``intorder`` the resolved quadrature order, ``fibres`` the checked raw
    directions (constant, per node or per cell) and ``fibres_q`` the same normalized at the
    quadrature points of ``scalar``, ``tethers`` part -> beta, ``pressures`` the loaded parts'
    names (their values come with every call, part -> pressure), ``clamped`` the clamped parts,
    ``volumetric`` ``{"kappa", "penalty"}`` or None with ``penalty`` its ``J -> (U, U', U'')`` on
    numpy arrays (:func:`afsi.materials.volumetric_penalty`), ``comm`` an MPI communicator or None,
    ``active`` the fibre of an active stress or None (its tension at the nodes comes with every call
    beside the pressures, :class:`afsi.solid.Loads`).

    Displacements ``u`` and forces are replicated flat node-major arrays ``(n_nodes * dim,)``.
    Newton's method works on the assembler's own *Newton vectors*: :meth:`newton_start` maps a
    displacement to one (clamped DoFs zero), :meth:`free_force` gives the force on the free DoFs
    in the layout of the steps, :meth:`solve_tangent` solves the tangent system there and
    :meth:`step` applies a step; :meth:`norm`, :meth:`max_abs` and :meth:`all_finite` are global
    reductions of those vectors. So scikit-fem's assembler works on the full arrays and
    dolfinx's on this rank's owned entries of a distributed vector, under one Newton loop.
    Inverted elements (``det F <= 0``) raise :class:`afsi.errors.InvertedElementError` on every
    rank; an ``where`` string (load step, time) ends its message.
    """

    dim: int
    comm: Any  # the MPI communicator the assembly runs on, or None when serial

    def force(self, u: FloatArray, pressures: dict[str, float], where: str = "") -> FloatArray:
        """The nodal force ``b`` (flat, replicated) at displacement ``u``."""
        ...

    def tangent(self, u: FloatArray, pressures: dict[str, float], where: str = "") -> Any:
        """``K = -d b / d u`` (no rows removed for clamped parts) as a scipy sparse matrix on the
        flat node-major DoFs, the same on every rank (the semi-implicit coupling's Lagrangian
        solve is replicated)."""
        ...

    def deformation_gradient(self, u: FloatArray, where: str = "") -> FloatArray:
        """``F`` at the quadrature points, ``(nel, nqp, d, d)`` (a distributed back end may
        raise NotImplementedError)."""
        ...

    def energy(self, u: FloatArray) -> float:
        """The stored energy (material, volumetric penalty, tethers; no follower pressure)."""
        ...

    def volume(self, u: FloatArray) -> float:
        """``int J dX``."""
        ...

    def newton_start(self, u: FloatArray) -> FloatArray:
        """The Newton vector of the displacement ``u`` with the clamped DoFs zero."""
        ...

    def newton_finish(self, x: FloatArray) -> FloatArray:
        """The replicated displacement of the Newton vector ``x``."""
        ...

    def free_force(self, x: FloatArray, pressures: dict[str, float], where: str) -> FloatArray:
        """The force on the free DoFs at the Newton vector ``x``, in the layout of the steps."""
        ...

    def solve_tangent(self, x: FloatArray, pressures: dict[str, float], where: str, r: FloatArray) -> FloatArray:
        """The Newton step ``K^-1 r`` on the free DoFs at ``x``; non-finite where the solve failed."""
        ...

    def step(self, x: FloatArray, du: FloatArray, alpha: float) -> FloatArray:
        """The Newton vector ``x + alpha du`` (a new array)."""
        ...

    def norm(self, a: FloatArray) -> float: ...

    def max_abs(self, a: FloatArray) -> float: ...

    def all_finite(self, a: FloatArray) -> bool: ...


def mpi_size_from_environment() -> int:
    """The number of MPI processes this one was started among (1 without mpirun), read from the
    launcher's environment, so that the scikit-fem back end needs no mpi4py."""
    for var in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        if os.environ.get(var, "").isdigit():
            return int(os.environ[var])
    return 1


@dataclass(frozen=True)
class Backend:
    """A back end by name: ``communicator()`` (the MPI communicator it runs on, or None),
    ``fluid_spaces(lower, upper, cells, order, comm, kernels=None)``, ``label(comm)`` for the plan
    and ``solid_assembler``, where its :class:`SolidAssembler` class is (``"module:Class"``;
    :meth:`assembler` imports it): an :class:`afsi.solid.Solid` is built with it
    (``Solid(mesh, material, assembler=backend.assembler(), comm=comm, ...)``), and a Solid
    without one takes :data:`DEFAULT`'s. The factories import the back end when called (so
    neither the registry nor the physics imports a back end, nor the registry the physics)."""

    name: str
    communicator: Callable[[], Any]
    fluid_spaces: Callable[..., FluidSpaces]
    label: Callable[[Any], str]
    solid_assembler: str

    def assembler(self) -> Any:
        """The back end's :class:`SolidAssembler` class (its module imported now)."""
        import importlib

        module, _, cls = self.solid_assembler.partition(":")
        return getattr(importlib.import_module(module), cls)


BACKENDS: dict[str, Backend] = {}
DEFAULT = "skfem"  # the back end of a scene without a ``backend`` key


def register(backend: Backend) -> Backend:
    """Adds a back end to :data:`BACKENDS` (a new back end is one :class:`Backend` and this call)."""
    BACKENDS[backend.name] = backend
    return backend


def get(name: str) -> Backend:
    """The back end ``name``; a :class:`SceneError` naming the valid ones otherwise."""
    if name not in BACKENDS:
        raise SceneError(f"backend: unknown back end {name!r}; valid: {', '.join(BACKENDS)}")
    return BACKENDS[name]


# -- scikit-fem (the default, pure pip) ------------------------------------------------------------


def _skfem_communicator() -> None:
    n = mpi_size_from_environment()
    if n > 1:
        raise SceneError(
            f"backend: this is one of {n} MPI processes, but the skfem back end "
            'runs on one; use --backend dolfinx (set backend = "dolfinx") for MPI runs'
        )
    return None


def _skfem_fluid(lower, upper, cells, order: int, comm: Any | None = None, kernels: str | None = None) -> FluidSpaces:
    from afsi.backends.skfem import BoxFluidSpaces

    if kernels not in (None, "lattice"):
        raise ValueError(f'kernels {kernels!r}: the skfem back end has the lattice kernels only ("assembled" is dolfinx\'s)')
    return BoxFluidSpaces(lower, upper, cells, order)


register(Backend("skfem", _skfem_communicator, _skfem_fluid, lambda comm: "scikit-fem", "afsi.backends.skfem.solid:SkfemSolidAssembler"))


# -- dolfinx (Debian's python3-dolfinx, MPI) -------------------------------------------------------


def _dolfinx_communicator() -> Any:
    try:
        import dolfinx  # noqa: F401
        from mpi4py import MPI
    except ImportError as e:
        raise SceneError(
            f"backend: dolfinx is not importable here ({e}); run with the dolfinx environment "
            "(.venv-dolfinx/bin/afsi, built by `make develop-dolfinx`)"
        ) from None
    return MPI.COMM_WORLD


def _dolfinx_fluid(lower, upper, cells, order: int, comm: Any | None = None, kernels: str | None = None) -> FluidSpaces:
    """The box's lattice kernels on a lattice split in slabs over the ranks (``"lattice"``, the
    default), or UFL forms in distributed PETSc matrices (``"assembled"``)."""
    if kernels in (None, "lattice"):
        from afsi.backends.lattice import SlabFluidSpaces

        return SlabFluidSpaces(lower, upper, cells, order, comm=comm)
    if kernels != "assembled":
        raise ValueError(f"fluid box: unknown kernels {kernels!r}; valid: lattice, assembled")
    from afsi.backends.dolfinx import DolfinxFluidSpaces

    return DolfinxFluidSpaces(lower, upper, cells, order, comm=comm)


def _dolfinx_label(comm: Any) -> str:
    n = 1 if comm is None else comm.size
    return f"dolfinx on {n} MPI process{'es' if n > 1 else ''}"


register(Backend("dolfinx", _dolfinx_communicator, _dolfinx_fluid, _dolfinx_label, "afsi.backends.dolfinx.solid:DolfinxSolidAssembler"))
