"""Finite-element back ends: meshes, spaces, assembly and DoF coordinates.

Each back end hands the physics layer the same small set of arrays and operators, and hands the
coupling core (:mod:`afsi.core`) DoF coordinates once and DoF values every step:

* :mod:`afsi.backends.skfem` (the default, pure pip): :class:`~afsi.backends.skfem.BoxFluidSpaces`,
  matrix-free Kronecker operators and fast diagonalization; the solid is :class:`afsi.solid.Solid`.
* :mod:`afsi.backends.dolfinx` (Debian's python3-dolfinx 0.5, in .venv-dolfinx): UFL forms, PETSc
  solvers, MPI: :class:`~afsi.backends.dolfinx.DolfinxFluidSpaces` and
  :class:`~afsi.backends.dolfinx.solid.DolfinxSolid`.

A scene picks one with its ``backend`` key (``afsi run --backend``). The fluid spaces' interface
(what :class:`afsi.fluid.ProjectionFluid`, :class:`afsi.fsi.ImmersedSolid` and
:class:`afsi.simulation.Simulation` call): ``dim``, ``order``, ``faces``, ``velocity_grid`` and
``pressure_grid`` (the global lattices), ``n_velocity``/``n_pressure`` and
``velocity_points``/``pressure_points`` (this process's DoFs), ``face_dofs``, ``mass``,
``pressure_mass``, ``divergence``, ``gradient``, ``convection``, ``helmholtz`` (the linear
solvers; ``SOLVERS`` and ``AUTO_SOLVER``), ``coupling(kernel)``, ``evaluate`` (point values),
``max_abs`` and ``all_finite`` (global reductions), ``to_lattice``/``from_lattice`` (global
lattice order, for outputs and checkpoints), and ``comm`` (None when serial).
"""

__all__ = ["dolfinx", "skfem"]
