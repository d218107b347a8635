"""The dolfinx back end (Debian's python3-dolfinx 0.5, in .venv-dolfinx): UFL forms, PETSc
solvers and MPI; the fluid's box spaces (:mod:`.fluid`) and the solid's assembly (:mod:`.solid`)."""

from afsi.backends.dolfinx.fluid import FACES, KERNELS, SOLVERS, DolfinxFluidSpaces, DolfinxHelmholtz

__all__ = ["FACES", "KERNELS", "SOLVERS", "DolfinxFluidSpaces", "DolfinxHelmholtz"]
