"""Define a new hyperelastic material in a few lines and evaluate its stress.

Only the strain energy is written; the stress P = dPsi/dF and the tangent A = dP/dF are derived
automatically by afsi.materials. The same psi works with UFL (pass ``ufl`` as ``m``).

    .venv/bin/python examples/custom_material.py
"""

import numpy as np

from afsi import materials


def psi_mooney_rivlin(F, p, fib, m):
    """Nearly incompressible Mooney-Rivlin: c1 (I1bar - 3) + c2 (I2bar - 3) + kappa/2 (ln J)^2."""
    C = m.dot(m.transpose(F), F)
    J = m.det(F)
    I1, I2 = m.tr(C), (m.tr(C) ** 2 - m.inner(C, C)) / 2
    return p["c1"] * (J ** (-2.0 / 3) * I1 - 3) + p["c2"] * (J ** (-4.0 / 3) * I2 - 3) + p["kappa"] / 2 * m.ln(J) ** 2


materials.define("mooney_rivlin", psi_mooney_rivlin, parameters=("c1", "c2", "kappa"))

mat = materials.make("mooney_rivlin", 3, c1=1.0, c2=0.5, kappa=100.0)
F = np.array([[1.2, 0.1, 0.0], [0.0, 0.95, 0.0], [0.0, 0.0, 0.9]])
P, A = mat.stress_and_tangent(F)
np.set_printoptions(precision=5, suppress=True)
print(mat)
print("F =\n", F)
print("Psi =", float(mat.energy(F)))
print("P =\n", P)
print("A shape:", A.shape, " major symmetry:", np.allclose(A, A.transpose(2, 3, 0, 1)))
