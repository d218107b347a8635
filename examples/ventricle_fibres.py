"""Land et al.'s rotating fibre field on the ventricle, drawn: the fibres of the endocardium,
the mid-wall and the epicardium (helix angle +90, 0 and -90 degrees) seen from the side.

    .venv/bin/python examples/ventricle_fibres.py [OUT.png]   # default docs/pictures/ventricle_fibres.png
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from afsi import meshes


def surface_points(t: float, n_u: int = 14, n_v: int = 20) -> np.ndarray:
    """Points of the wall at transmural coordinate ``t`` on Land et al.'s (u, v) grid (mm), the
    side facing the viewer (-y)."""
    rs, rl = 7.0 + 3.0 * t, 17.0 + 3.0 * t
    u = np.linspace(-np.pi + 0.15, -np.arccos(5.0 / rl) - 0.05, n_u)
    v = np.linspace(0.2, np.pi - 0.2, n_v)  # y < 0 (sin u < 0)
    U, V = np.meshgrid(u, v)
    return np.stack([rs * np.sin(U) * np.cos(V), rs * np.sin(U) * np.sin(V), rl * np.cos(U)], axis=-1).reshape(-1, 3)


def main(out: str) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(10, 5), sharey=True)
    for ax, (t, label) in zip(axes, [(0.0, "endocardium, +90"), (0.5, "mid-wall, 0"), (1.0, "epicardium, -90")]):
        X = surface_points(t)
        f = meshes.ventricle_fibres(X)["f"]
        front = X[:, 1] < 0
        X, f = X[front], f[front]
        steep = np.degrees(np.arcsin(np.clip(np.abs(f[:, 2]), 0, 1)))
        ax.quiver(X[:, 0], X[:, 2], f[:, 0], f[:, 2], steep, cmap="viridis", pivot="mid", scale=14, width=0.005, headlength=0, headaxislength=0)
        ax.set_title(f"{label} degrees")
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("z (mm)")
    fig.suptitle("fibre directions (x-z components; colour: angle from the horizontal)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/pictures/ventricle_fibres.png")
