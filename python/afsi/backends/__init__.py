"""Finite-element back ends: meshes, spaces, assembly and DoF coordinates.

Each back end hands the physics layer the same small set of arrays and operators, and hands the
coupling core (:mod:`afsi.core`) DoF coordinates once and DoF values every step:

* :mod:`afsi.backends.skfem` (the default, pure pip): :class:`~afsi.backends.skfem.BoxFluidSpaces`,
  matrix-free Kronecker operators and fast diagonalization; the solid is :class:`afsi.solid.Solid`.
* :mod:`afsi.backends.dolfinx` (Debian's python3-dolfinx 0.5, in .venv-dolfinx): MPI; the solid is
  :class:`~afsi.backends.dolfinx.solid.DolfinxSolid` (UFL forms, PETSc solvers), the fluid by
  default :class:`~afsi.backends.lattice.SlabFluidSpaces` (:mod:`afsi.backends.lattice`: the box's
  kernels on a lattice split in slabs over the ranks), else the UFL-assembled
  :class:`~afsi.backends.dolfinx.DolfinxFluidSpaces`.

A scene picks one with its ``backend`` key (``afsi run --backend``), through the registry
:data:`afsi.backends.base.BACKENDS`. What a back end supplies is written down as typed Protocols in
:mod:`afsi.backends.base`: :class:`~afsi.backends.base.FluidSpaces` (what
:class:`afsi.fluid.ProjectionFluid`, :class:`afsi.fsi.ImmersedSolid` and :class:`afsi.run.Simulation`
call) and :class:`~afsi.backends.base.SolidAssembler` (what :class:`afsi.solid.Solid` calls).
"""

__all__ = ["base", "dolfinx", "lattice", "skfem"]
