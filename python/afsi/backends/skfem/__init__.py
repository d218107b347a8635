"""The scikit-fem back end (the default, pure pip): the fluid's box spaces with matrix-free
Kronecker operators and fast diagonalization (:mod:`.fluid`)."""

from afsi.backends.skfem.fluid import (
    FACES,
    SOLVERS,
    BoxFluidSpaces,
    _Helmholtz,
    box_mesh,
    lagrange_element,
    laplace_form,
    mass_form,
)

__all__ = ["FACES", "SOLVERS", "BoxFluidSpaces", "_Helmholtz", "box_mesh", "lagrange_element", "laplace_form", "mass_form"]
