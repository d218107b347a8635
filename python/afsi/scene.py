"""Scenes: what to simulate, as nested dicts (the structure of a TOML scene file).

A scene is a built-in name or a TOML file. :func:`resolve` returns the complete scene: the
built-in's defaults (or the file), with ``overrides`` applied by dotted key
(``{"fluid.viscosity": 0.01}``). Unknown keys are errors that name the key and suggest the nearest
valid one; values are checked for type and range.

Velocity boundary values are expressions in ``x``, ``y``, ``z`` and ``t`` (numpy functions
``sin``, ``cos``, ``exp``, ``sqrt``, ``pi``, ...), one per component, e.g. the valve inlet
``["5 * (sin(2 * pi * t) + 1.1) * y * (1.61 - y)", "0"]``.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from afsi.errors import SceneError

__all__ = [
    "BODY",
    "BUILTIN",
    "SceneError",
    "body_tables",
    "by_subdomain",
    "field_expression",
    "parse_overrides",
    "parse_value",
    "resolve",
    "scalar_expression",
    "key_reference",
    "scene_toml",
    "toml_value",
    "velocity_expression",
]


def _cylinder_channel(peak: float) -> dict[str, Any]:
    """The fluid of Schafer and Turek's channel (2.2 x 0.41, viscosity 1e-3, density 1) with the
    parabolic inflow of peak speed ``peak`` (mean speed 2/3 of it), traction-free outflow."""
    return {
        "lower": [0.0, 0.0],
        "upper": [2.2, 0.41],
        "cells": [220, 41],
        "order": 2,
        "density": 1.0,
        "viscosity": 0.001,
        "scheme": "chorin",
        "solver": "auto",
        "boundary": {
            "x-": {"velocity": [f"4 * {peak} * y * (0.41 - y) / 0.41**2", "0"]},
            "x+": "traction",
            "y-": "noslip",
            "y+": "noslip",
        },
    }


BUILTIN: dict[str, dict[str, Any]] = {
    "lid_driven_cavity": {
        "description": "unit square, lid velocity (1, 0) on y = 1, no slip elsewhere, density 1 (Re = 1 / viscosity)",
        "effects": ["fluid", "viscosity", "convection"],
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "cells": [32, 32],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.01,
            "scheme": "chorin",
            "solver": "auto",
            "boundary": {"x-": "noslip", "x+": "noslip", "y-": "noslip", "y+": {"velocity": ["1", "0"]}},
        },
        "time": {"dt": 0.01, "end": 20.0},
    },
    "ellipse_relaxation": {
        "description": (
            "unit box of fluid, no slip; a neo-Hookean disc (radius 0.2) started stretched to the ellipse 0.25 x 0.16 relaxes back to the circle"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity"],
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "cells": [32, 32],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.1,
            "scheme": "chorin",
            "solver": "auto",
            "boundary": {"x-": "noslip", "x+": "noslip", "y-": "noslip", "y+": "noslip"},
        },
        "solid": {
            "mesh": {"kind": "disc", "center": [0.5, 0.5], "radius": 0.2, "refinements": 4, "element": "P2"},
            "material": {"name": "neo_hookean", "mu": 1.0, "lmbda": 1.0},
            "initial": {"center": [0.5, 0.5], "stretch": [1.25, 0.8]},
        },
        "coupling": {"kernel": "ib4", "integrator": "euler"},
        "time": {"dt": 0.001, "end": 1.0},  # afsi accuracy: the circle of equal area (radius sqrt(0.25 * 0.16) = 0.2) is the answer.
        "accuracy": {"measure": "circle_deviation", "reference": "exact", "radius": 0.2},
    },
    "valve2d": {
        "description": (
            "idealized 2D heart valve (Kamensky et al. 2015, AFSI paper): two neo-Hookean leaflets tethered to the walls "
            "of a channel with pulsatile inflow; top-leaflet tip probe"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity", "tethers"],
        # Units cm, g, s with rho, mu and E divided by 100 (the same dynamics as rho = 100,
        # mu = 10, E = 5.6e7 of Kamensky et al. 2015, CMAME 284; the public AFSI demo runs it so).
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [8.0, 1.61],
            "cells": [256, 64],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.1,
            "scheme": "chorin",
            "solver": "auto",
            "boundary": {
                "x-": {"velocity": ["5 * (sin(2 * pi * t) + 1.1) * y * (1.61 - y)", "0"]},
                "x+": "traction",
                "y-": "noslip",
                "y+": "noslip",
            },
        },
        "solid": {
            "mesh": {"kind": "valve_leaflets", "cells_through": 2, "cells_along": 40, "element": "P2"},
            "material": {"name": "neo_hookean", "E": 5.6e5, "nu": 0.4},
            "tethers": {"lower_tether": 1.0e8, "upper_tether": 1.0e8},
        },
        "coupling": {"kernel": "ib4", "integrator": "euler"},
        # The top-leaflet tip (reference point); columns tip_dx, tip_dy of probes.csv.
        "probes": {"tip": {"point": [1.9894, 0.91]}},
        "reference": {
            "tip_dx": ["valve2d/tip_x_kamensky2015_ale", "valve2d/tip_x_black2025_m3", "valve2d/tip_x_black2025_m2"],
            "tip_dy": ["valve2d/tip_y_kamensky2015_ale", "valve2d/tip_y_black2025_m3", "valve2d/tip_y_black2025_m2"],
        },
        # dt: the paper's 1e-4 is beyond the explicit coupling's stability limit on 256 x 64
        # cells (about 4.4e-5 with P2 leaflets; see docs/numerics.md, "Fluid-structure interaction").
        "time": {"dt": 4.0e-5, "end": 3.0},
        # the picture of the valve open (the top tip highest at t = 2.34 in the last cycle)
        "output": {"frames": 30, "probe_every": 10, "pictures": {"times": [2.3]}},
        "units": {"length": "cm", "time": "s", "mass": "g"},
        # afsi accuracy: the tip curves against Kamensky et al. 2015 over the run (probes every 10 steps).
        "accuracy": {
            "measure": "probe_curves",
            "reference": "published",
            "probe_every": 10,
            "curves": {"tip_dx": "valve2d/tip_x_kamensky2015_ale", "tip_dy": "valve2d/tip_y_kamensky2015_ale"},
        },
    },
    "disc_in_cavity": {
        "description": "an elastic neo-Hookean disc (radius 0.2, centre (0.6, 0.5)) carried round the lid-driven cavity (lid velocity 1, Re 100)",
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity"],
        "__base__": "lid_driven_cavity",  # its fluid (Re 100)
        "solid": {
            "mesh": {"kind": "disc", "center": [0.6, 0.5], "radius": 0.2, "refinements": 3, "element": "P2"},
            # mu (F - F^-T): the AFSI demo's disc
            "material": {"name": "neo_hookean", "mu": 0.1, "lmbda": 0.0},
        },
        "coupling": {"kernel": "ib4", "integrator": "euler"},
        "probes": {"centre": {"point": [0.6, 0.5]}},
        "time": {"dt": 0.005, "end": 10.0},
        "output": {"frames": 50, "probe_every": 2},
    },
    "valve2d_fibres": {
        "description": (
            "the 2D valve with fibre-reinforced leaflets (AFSI paper): fibres at solid.fibres.f.angle degrees (45, 60, "
            "75), mirrored in the upper leaflet"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity", "fibres", "tethers"],
        "__base__": "valve2d",
        "solid": {
            "mesh": {"kind": "valve_leaflets", "cells_through": 2, "cells_along": 40, "element": "P2"},
            # C0 = 2e7, C1 = 5 C0, kappa_s = 1e7 divided by 100 like rho, mu and E of valve2d.
            "material": {"name": "valve_fibre", "C0": 2.0e5, "C1": 1.0e6, "kappa_s": 1.0e5},
            "fibres": {"f": {"angle": 45.0, "mirrored": ["upper"]}},
            "tethers": {"lower_tether": 1.0e8, "upper_tether": 1.0e8},
        },
    },
    "ventricle3d": {
        "description": (
            "the Land et al. 2015 left ventricle (in cm) immersed in a box of fluid of the AFSI paper's density 1 and "
            "viscosity 0.04 g/(cm s): Guccione C = 10 kPa, base tethered, endocardial pressure ramped to 10 kPa over 0.1 s; "
            "the adjoint load vector, skew-symmetric Adams-Bashforth convection and dt 5e-5 (each of the AFSI code's "
            "choices fails here: docs/coupling.md); volumetric penalty kappa 100 kPa, not Land et al.'s 1000 kPa"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity", "fibres", "pressure", "tethers"],
        # Units cm, g, s (1 kPa = 1e4 dyn/cm^2). Coarse default; the paper's resolution:
        # --set fluid.cells=[64,64,64] --set solid.mesh.h=0.1 (17,958 tetrahedra; the paper has 17,879).
        "fluid": {
            "lower": [-2.0, -2.0, -3.6],
            "upper": [2.0, 2.0, 0.8],
            "cells": [16, 16, 16],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.04,
            "scheme": "chorin",
            # forward Euler's convective form makes energy here (the projected velocity is
            # divergence-free only approximately) and is unstable at dt U^2 / (2 nu) > 1
            "convection_scheme": "ab3",
            "convection_form": "skew",
            "solver": "auto",
            # A closed box: the cavity fills from the fluid around the ventricle through the base
            # opening. (A traction-free face takes in fluid as the ventricle inflates, and with
            # explicit convection that backflow diverges within 0.02 s.)
            "boundary": {"x-": "noslip", "x+": "noslip", "y-": "noslip", "y+": "noslip", "z-": "noslip", "z+": "noslip"},
        },
        "solid": {
            # h 0.2: 2,260 tetrahedra, two or more through the wall. At h 0.3 one spans the wall at the
            # equator, and the quasi-static solve of this solid inverts it at 85% of the load.
            "mesh": {"kind": "ventricle", "h": 0.2, "element": "P2", "rs_endo": 0.7, "rl_endo": 1.7, "rs_epi": 1.0, "rl_epi": 2.0, "z_base": 0.5},
            "material": {"name": "guccione", "C": 1.0e5, "bf": 1.0, "bt": 1.0, "bfs": 1.0, "kappa": 0.0},
            "volumetric": {"kappa": 1.0e6, "penalty": "log"},
            "fibres": {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]},
            "tethers": {"base": 1.0e7},
            "pressure": {"endocardium": "1e5 * minimum(t / 0.1, 1)"},
        },
        # the adjoint load: the mass load makes energy in this loaded, nearly resting solid
        "coupling": {"kernel": "ib4", "integrator": "euler", "load": "adjoint"},
        "probes": {"endocardial_apex": {"point": [0.0, 0.0, -1.7]}, "epicardial_apex": {"point": [0.0, 0.0, -2.0]}},
        # dt 5e-5, half the measured limit: 1e-4 runs to the end, 1.5e-4 inverts an element at
        # t = 0.087 once the wall has stiffened under load (2e-4 at 0.057, 3e-4 within 12 steps)
        "time": {"dt": 5.0e-5, "end": 0.3},
        "output": {"frames": 30, "probe_every": 10},
        "units": {"length": "cm", "time": "s", "mass": "g"},
    },
    "ventricle3d_beating": {
        "description": (
            "the ventricle3d left ventricle beating in its box of fluid (density 1, viscosity 0.04 g/(cm s)): an "
            "active tension along fibres that turn from +90 (endocardium) to -90 degrees (epicardium) through the "
            "wall, a twitch of 20 kPa every 0.8 s lasting 0.3 s (tapered to 0 on the long axis), no endocardial "
            "load, semi_implicit at dt 2e-4; the cavity's volume and its fluid pressure every step, the "
            "pressure-volume loop, stroke volume and ejection fraction"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity", "fibres", "active", "tethers"],
        "__base__": "ventricle3d",  # its box and fluid
        "solid": {
            "mesh": {"kind": "ventricle", "h": 0.2, "element": "P2", "rs_endo": 0.7, "rl_endo": 1.7, "rs_epi": 1.0, "rl_epi": 2.0, "z_base": 0.5},
            "material": {"name": "guccione", "C": 1.0e5, "bf": 1.0, "bt": 1.0, "bfs": 1.0, "kappa": 0.0},
            "volumetric": {"kappa": 1.0e6, "penalty": "log"},
            "fibres": {
                "f": {"rule": "helix", "endo": 90.0, "epi": -90.0},
                "s": {"rule": "helix", "endo": 90.0, "epi": -90.0, "part": "sheet"},
                "n": {"rule": "helix", "endo": 90.0, "epi": -90.0, "part": "normal"},
            },
            "tethers": {"base": 1.0e7},
            # T_a = 2e5 sin^2(pi s / 0.3) for s = t mod 0.8 below 0.3, else 0 (dyn/cm^2), tapered
            # to 0 on the long axis over 0.15 cm: there the fibre field has no limit (it turns
            # round the axis), and with the full tension an apical element inverts in the third
            # contraction (element 1663 at t = 1.714, under forward Euler at 5e-5 and
            # semi_implicit at 2e-4 alike).
            "active": {
                "tension": "2e5 * sin(pi * mod(t, 0.8) / 0.3)**2 * (mod(t, 0.8) < 0.3) * (1 - exp(-(x**2 + y**2) / 0.15**2))",
                "fibre": "f",
            },
        },
        "probes": {
            "endocardial_apex": {"point": [0.0, 0.0, -1.7]},
            "epicardial_apex": {"point": [0.0, 0.0, -2.0]},
            "cavity": {"cavity": "endocardium", "closed_by": "base", "period": 0.8},
            "cavity_pressure": {"pressure": "cavity"},  # at the cavity's centroid
        },
        # The contracted wall's wave speed is 8.7x its value at rest (the guard's estimate at
        # t = 1.714: an explicit limit of 3e-5, below ventricle3d's 5e-5); the implicit elastic
        # force has no such limit, and at 2e-4 costs about what forward Euler at 5e-5 does per
        # simulated time (62 against 15 ms a step, measured).
        "coupling": {"kernel": "ib4", "integrator": "semi_implicit", "load": "adjoint"},
        "time": {"dt": 2.0e-4, "end": 2.4},
        "output": {"frames": 48, "probe_every": 1},
    },
    "land_beam": {
        "description": (
            "Land et al. 2015 problem 1: Guccione beam [0,10]x[0,1]x[0,1] mm clamped at x = 0, 0.004 kPa follower pressure on z = 0 (quasi-static)"
        ),
        "effects": ["solid", "elasticity", "fibres", "pressure"],
        "solid": {
            "mesh": {"kind": "land_beam", "cells": [20, 2, 2], "element": "P2"},
            "material": {"name": "guccione", "C": 2.0, "bf": 8.0, "bt": 2.0, "bfs": 4.0, "kappa": 0.0},
            # Near incompressibility: kappa/2 (ln Jbar)^2 of the element-mean Jacobian (no locking).
            "volumetric": {"kappa": 1000.0, "penalty": "log"},
            "fibres": {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]},
            "clamped": ["x-"],
            "pressure": {"z-": 0.004},
        },
        # Quasi-static: the loads ramp with t / end; dt is the load increment.
        "time": {"dt": 0.1, "end": 1.0},
        "units": {"length": "mm", "pressure": "kPa"},
    },
    "land_ventricle": {
        "description": (
            "Land et al. 2015 problem 2: truncated-ellipsoid left ventricle, Guccione C = 10 kPa, base fixed, 10 kPa "
            "endocardial pressure (quasi-static)"
        ),
        "effects": ["solid", "elasticity", "fibres", "pressure"],
        "solid": {
            # gmsh's tetrahedra (6,001 at h 1.5; --set solid.mesh.layers=N meshes the wall in N
            # layers whatever h). Near incompressibility is Nagtegaal's mean dilatation (kappa 1000:
            # each element's mean J held at 1). Guccione's energy is a function of the Green strain,
            # finite as det F -> 0, so without a pointwise term a coarse P2 element bends until
            # det F = 0 at one quadrature point while its mean J stays 1 (h 2.5 to 4, next to the
            # clamped base). The material's own log penalty with kappa 1 kPa (a thousandth of the
            # mean dilatation's) is that barrier: every P2 mesh from h 4 to 1.25 then converges.
            "mesh": {"kind": "ventricle", "h": 1.5, "element": "P2"},
            "material": {"name": "guccione", "C": 10.0, "bf": 1.0, "bt": 1.0, "bfs": 1.0, "kappa": 1.0, "penalty": "log"},
            "volumetric": {"kappa": 1000.0, "penalty": "log"},
            "fibres": {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]},
            "clamped": ["base"],
            "pressure": {"endocardium": 10.0},
        },
        "units": {"length": "mm", "pressure": "kPa"},
        "time": {"dt": 0.1, "end": 1.0},  # afsi accuracy: deformed z of the apices against Land et al. 2015 (value: their reported
        # result; band: the spread of the published codes).
        "accuracy": {
            "measure": "apex_published",
            "reference": "published",
            "points": {
                "endocardial_apex": {"point": [0.0, 0.0, -17.0], "axis": 2, "value": -26.6, "band": [-26.9, -26.4]},
                "epicardial_apex": {"point": [0.0, 0.0, -20.0], "axis": 2, "value": -28.3, "band": [-28.5, -28.1]},
            },
        },
    },
    "land_ventricle_active": {
        "description": (
            "Land et al. 2015 problem 3: the problem-2 ventricle contracting, Guccione C = 2 kPa, bf 8, bt 2, bfs 4, "
            "fibres from +90 (endocardium) to -90 degrees (epicardium) through the wall, base fixed, 15 kPa "
            "endocardial pressure and 60 kPa active tension along the fibres, both ramped (quasi-static)"
        ),
        "effects": ["solid", "elasticity", "fibres", "active", "pressure"],
        "__base__": "land_ventricle",  # its units
        "solid": {
            # Four layers of tetrahedra through the wall (the fibre turns by 180 degrees through it:
            # gmsh's tetrahedra, about two through it, are off by 0.8 mm at h = 1.5); near
            # incompressibility and the material's barrier as in land_ventricle.
            "mesh": {"kind": "ventricle", "h": 2.0, "layers": 4, "element": "P2"},
            "volumetric": {"kappa": 1000.0, "penalty": "log"},
            "clamped": ["base"],
            "material": {"name": "guccione", "C": 2.0, "bf": 8.0, "bt": 2.0, "bfs": 4.0, "kappa": 1.0, "penalty": "log"},
            "fibres": {
                "f": {"rule": "helix", "endo": 90.0, "epi": -90.0},
                "s": {"rule": "helix", "endo": 90.0, "epi": -90.0, "part": "sheet"},
                "n": {"rule": "helix", "endo": 90.0, "epi": -90.0, "part": "normal"},
            },
            "active": {"tension": 60.0, "fibre": "f"},
            "pressure": {"endocardium": 15.0},
        },
        "time": {"dt": 0.05, "end": 1.0},
        # afsi accuracy: deformed z of the apices against the one refined participant's result that
        # Land et al. 2015 report for problem 3 (no band across the codes is published).
        "accuracy": {
            "measure": "apex_published",
            "reference": "published",
            "points": {
                "endocardial_apex": {"point": [0.0, 0.0, -17.0], "axis": 2, "value": -12.35},
                "epicardial_apex": {"point": [0.0, 0.0, -20.0], "axis": 2, "value": -15.45},
            },
        },
    },
    "cylinder_2d1": {
        "description": (
            "Schafer and Turek (1996) test case 2D-1: flow past a cylinder (diameter 0.1, centre (0.2, 0.2)) in a "
            "2.2 x 0.41 channel, parabolic inflow of mean speed 0.2 (Re 20), steady; the cylinder held by a penalty over "
            "its area; drag and lift coefficients against the published intervals"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "held"],
        "fluid": _cylinder_channel(0.3),
        "solid": {
            # refinements 4: the P2 nodes about half the velocity lattice's spacing apart (one
            # more per doubling of fluid.cells). kappa: the penalty per unit area; the largest
            # deviation of a node from its place is reported (solid_deviation).
            "mesh": {"kind": "disc", "center": [0.2, 0.2], "radius": 0.05, "refinements": 4, "element": "P2"},
            "held": {"kappa": 1.0e5},
            "forces": {
                "about": [0.2, 0.2],
                "coefficients": {"density": 1.0, "speed": 0.2, "length": 0.1},
                "published": {"drag_coefficient": [5.57, 5.59], "lift_coefficient": [0.0104, 0.011]},
            },
        },
        # Forward Euler: its penalty limit 1.8 sqrt(rho / kappa) = 5.7e-3 is above the step the
        # flow needs, and a semi-implicit step (the penalty's tangent implicit) costs several
        # explicit ones here (the kernel couples each node with the hundreds in its reach).
        # ib3: the narrowest kernel's support (1.5 lattice spacings either side of the surface)
        # inflates the held body least: its drag error is below ib4's on every lattice of the
        # accuracy study (docs/accuracy.md), and its penalty limit the same (measured).
        "coupling": {"kernel": "ib3", "integrator": "euler", "load": "adjoint"},
        "time": {"dt": 0.004, "end": 12.0},
        "output": {"frames": 12, "probe_every": 10},
        "units": {"length": "m", "time": "s", "mass": "kg", "pressure": "Pa"},  # Schafer and Turek's
        # afsi accuracy: the drag coefficient at the end against the published interval's midpoint
        # (the lift is in the table too)
        "accuracy": {"measure": "forces_published", "reference": "published", "values": ["drag_coefficient"]},
    },
    "cylinder_2d2": {
        "description": (
            "Schafer and Turek (1996) test case 2D-2: cylinder_2d1's channel with mean inflow speed 1 (Re 100): periodic "
            "vortex shedding; maximal drag and lift coefficients and the Strouhal number against the published intervals"
        ),
        "effects": ["fluid", "viscosity", "convection", "solid", "held"],
        "__base__": "cylinder_2d1",
        # AB3: forward Euler's explicit convection is unstable without viscous damping
        "fluid": _cylinder_channel(1.5) | {"convection_scheme": "ab3"},
        "solid": {
            "mesh": {"kind": "disc", "center": [0.2, 0.2], "radius": 0.05, "refinements": 4, "element": "P2"},
            # stiffer than cylinder_2d1's (the forces are ten times larger; kappa 1e5 lets the
            # surface nodes drift by 0.4 D on 110 x 20 cells), as stiff as the step allows: the
            # penalty limit 1.8 sqrt(rho / kappa) is 5.7e-4
            "held": {"kappa": 1.0e7},
            "forces": {
                "about": [0.2, 0.2],
                "coefficients": {"density": 1.0, "speed": 1.0, "length": 0.1},
                "published": {"max_drag_coefficient": [3.22, 3.24], "max_lift_coefficient": [0.99, 1.01], "strouhal": [0.295, 0.305]},
            },
        },
        # dt: the AB3 convection is stable while dt (|u| + |v|) / h < 0.34 (docs/numerics.md, "The fluid"), and
        # |u| + |v| reaches about 3 beside the cylinder: 5.7e-4 at the lattice spacing 0.005 of
        # 220 x 41 cells (2e-3 fails at t = 0.17 on 110 x 20, where 1e-3 runs)
        "time": {"dt": 5.0e-4, "end": 8.0},
        "output": {"frames": 40, "probe_every": 5},
        "accuracy": {"measure": "forces_published", "reference": "published", "values": ["max_drag_coefficient", "strouhal"]},
    },
    "taylor_green": {
        "description": (
            "decaying Taylor-Green vortex on the unit square (an exact Navier-Stokes solution): the exact velocity on "
            "every face and at t = 0; accuracy against it"
        ),
        "effects": ["fluid", "viscosity", "convection"],
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "cells": [16, 16],
            "order": 2,
            "density": 1.0,
            "viscosity": 0.05,
            "scheme": "chorin",
            "solver": "auto",
            "boundary": {
                face: {
                    "velocity": ["-cos(pi * x) * sin(pi * y) * exp(-2 * pi**2 * 0.05 * t)", "sin(pi * x) * cos(pi * y) * exp(-2 * pi**2 * 0.05 * t)"]
                }
                for face in ("x-", "x+", "y-", "y+")
            },
            "initial": ["-cos(pi * x) * sin(pi * y)", "sin(pi * x) * cos(pi * y)"],
        },
        "time": {"dt": 0.01, "end": 0.5},
        "accuracy": {
            "measure": "velocity_exact",
            "reference": "exact",
            "exact": ["-cos(pi * x) * sin(pi * y) * exp(-2 * pi**2 * 0.05 * t)", "sin(pi * x) * cos(pi * y) * exp(-2 * pi**2 * 0.05 * t)"],
        },
    },
}

FREE = "free"  # a table whose keys the scene chooses (boundary faces, material parameters, ...)

BODY: dict[str, Any] = {
    "mesh": FREE,
    "material": FREE,
    "fibres": FREE,
    "active": FREE,  # {tension = number or expression in t, x, y, z, fibre = a name in fibres}
    "tethers": FREE,
    "pressure": FREE,
    "volumetric": FREE,
    "initial": FREE,
    "clamped": None,
    "intorder": None,
    "held": FREE,  # {kappa = ..., subdomains = [...]}: held in place by a penalty
    "driven": FREE,  # {kappa = ..., position = [expressions in x, y, z, t], subdomains = [...]}
    "forces": FREE,  # {about = [...], coefficients = {density, speed, length}, published = {...}}
}
"""The keys of one body (the ``solid`` table, or each table of ``solids``)."""

SCHEMA: dict[str, Any] = {
    "description": None,
    "effects": None,
    "backend": None,
    "fluid": {
        k: None
        for k in ("lower", "upper", "cells", "order", "density", "viscosity", "scheme", "convection_scheme", "convection_form", "solver", "kernels")
    }
    | {"boundary": FREE, "body_force": None, "initial": None},
    "solid": BODY,
    "solids": FREE,  # several bodies: name = a table of BODY's keys (checked by _check_bodies)
    "coupling": {"kernel": None, "integrator": None, "load": None},
    "probes": FREE,
    "reference": FREE,
    "time": {"dt": None, "end": None, "stability_check": None},
    "output": {"frames": None, "every": None, "probe_every": None, "checkpoint_every": None, "pictures": None},
    # the names of the scene's units, for pictures and plots (values are plain numbers in them)
    "units": {"length": None, "time": None, "mass": None, "pressure": None},
    "accuracy": FREE,  # afsi accuracy: the error measure and its reference (afsi/accuracy.py)
}
"""Every key a scene may have (``None``: a value; ``FREE``: a table of the scene's own keys).
Overrides may set any of them, also ones the built-in scene leaves out."""


def _inherit() -> None:
    """A built-in with ``"__base__"`` is its base with the listed top-level tables replaced."""
    for name, sc in BUILTIN.items():
        base = sc.pop("__base__", None)
        if base is not None:
            BUILTIN[name] = copy.deepcopy(BUILTIN[base]) | sc


_inherit()

_EXPR_NAMES = {
    name: getattr(np, name)
    for name in ("sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "sinh", "cosh", "arctan", "minimum", "maximum", "mod", "where")
}
_EXPR_NAMES["pi"] = np.pi


def _compile(text: Any, key: str, what: str):
    """``text`` compiled as one expression; a SyntaxError is one line naming ``key``."""
    try:
        return compile(str(text), key, "eval")
    except SyntaxError as e:
        raise SceneError(f"{key}: cannot parse {what} {text!r}: {e.msg}") from None


def _evaluate(code, env: Mapping[str, Any], key: str, text: Any, what: str, cast: Callable[[Any], Any] = lambda v: v) -> Any:
    """``cast`` of the compiled expression's value with the names ``env`` beside
    :data:`_EXPR_NAMES`; any error is one line naming ``key``."""
    try:
        return cast(eval(code, {"__builtins__": {}}, dict(_EXPR_NAMES, **env)))  # noqa: S307 - restricted namespace
    except Exception as e:  # noqa: BLE001 - reported with the key
        raise SceneError(f"{key}: cannot evaluate {what} {text!r}: {e}") from None


def _coordinates(x: np.ndarray) -> dict[str, np.ndarray]:
    """The names ``x``, ``y``, ``z`` of points ``(dim, n)`` (``z`` zero in 2D)."""
    return {"x": x[0], "y": x[1], "z": x[2] if len(x) > 2 else 0.0 * x[0]}


def velocity_expression(components, dim: int, key: str) -> Callable[[np.ndarray, float], np.ndarray]:
    """``g(x, t)`` from one expression string per component; errors name ``key``."""
    if not isinstance(components, (list, tuple)) or len(components) != dim or not all(isinstance(c, (str, int, float)) for c in components):
        raise SceneError(f"{key}: give {dim} velocity expressions (strings in x, y, z, t), got {components!r}")
    codes = [_compile(c, key, "velocity expression") for c in components]

    def g(x: np.ndarray, t: float) -> np.ndarray:
        env = dict(_coordinates(x), t=float(t))
        return np.array(
            [
                np.broadcast_to(np.asarray(_evaluate(code, env, key, c, "velocity expression"), dtype=float), x[0].shape)
                for c, code in zip(components, codes)
            ]
        )

    g(np.zeros((dim, 1)), 0.0)  # evaluate once so that unknown names fail at set-up
    return g


def region_expression(text: Any, dim: int, key: str) -> Callable[[np.ndarray], np.ndarray]:
    """``inside(x)``: a condition in ``x``, ``y`` (``z``) (e.g. ``"x > 0.25"``,
    ``"(x - 0.2)**2 + (y - 0.2)**2 < 0.05**2"``, combined with ``&`` and ``|``) at points ``x``
    ``(dim, n)`` as a boolean array ``(n,)``."""
    if not isinstance(text, str):
        raise SceneError(f"{key}: give a condition in x, y{', z' if dim == 3 else ''} as a string, got {text!r}")
    code = _compile(text, key, "condition")

    def inside(x: np.ndarray) -> np.ndarray:
        v = _evaluate(code, _coordinates(x), key, text, "condition", np.asarray)
        if v.dtype != bool:
            raise SceneError(f"{key}: {text!r} is not a condition (true or false at each point; compare with <, >, ==)")
        return np.broadcast_to(v, x[0].shape)

    inside(np.zeros((dim, 1)))  # so that unknown names fail at set-up
    return inside


def scalar_expression(text: str, key: str) -> Callable[[float], float]:
    """``p(t)`` from an expression in ``t`` (e.g. a ramp ``"1e5 * minimum(t / 0.05, 1)"``)."""
    code = _compile(text, key, "expression")

    def p(t: float) -> float:
        return _evaluate(code, {"t": float(t)}, key, text, "expression", float)

    p(0.0)
    return p


def field_expression(text: str, key: str) -> Callable[[float, np.ndarray], np.ndarray]:
    """``g(t, X)``: an expression in ``t`` and ``x``, ``y`` (``z``) (e.g. a twitch
    ``"6e5 * sin(pi * mod(t, 0.8) / 0.3)**2 * (mod(t, 0.8) < 0.3)"``) at points ``X`` ``(dim, n)``
    as an array ``(n,)``."""
    code = _compile(text, key, "expression")

    def g(t: float, X: np.ndarray) -> np.ndarray:
        value = _evaluate(code, dict(_coordinates(X), t=float(t)), key, text, "expression", lambda v: np.asarray(v, dtype=float))
        return np.broadcast_to(value, X[0].shape)

    g(0.0, np.zeros((3, 1)))  # so that unknown names fail at set-up
    return g


def _load(name_or_path: str) -> dict[str, Any]:
    if name_or_path in BUILTIN:
        return copy.deepcopy(BUILTIN[name_or_path])
    if name_or_path.endswith(".toml") or os.path.exists(name_or_path):
        try:
            with open(name_or_path, "rb") as fh:
                return tomllib.load(fh)
        except OSError as e:
            raise SceneError(f"cannot read scene file {name_or_path}: {e.strerror}") from None
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"scene file {name_or_path}: {e}") from None
    near = difflib.get_close_matches(name_or_path, BUILTIN, n=1)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    raise SceneError(f"unknown scene {name_or_path!r}{hint} Built-in scenes: {', '.join(sorted(BUILTIN))}")


def _keys(d: Mapping[str, Any], prefix: str = "") -> list:
    out = []
    for k, v in d.items():
        path = f"{prefix}{k}"
        out.append(path)
        if isinstance(v, dict):
            out.extend(_keys(v, path + "."))
    return out


def _set(scene: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    bodies = scene.get("solids")
    if parts[0] == "solids" and len(parts) > 2 and isinstance(bodies, dict) and parts[1] not in bodies:
        # a key inside a body the scene does not have: a misspelt name (a new body is set whole)
        near = difflib.get_close_matches(parts[1], list(bodies), n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise SceneError(
            f"{key}: unknown body {parts[1]!r}{hint}; the scene's bodies: {', '.join(bodies)} "
            f"(to add a body, set its whole table: --set 'solids.{parts[1]}={{...}}')"
        )
    node: dict[str, Any] = scene
    schema: Any = SCHEMA
    for i, p in enumerate(parts):
        if schema is not FREE and (not isinstance(schema, dict) or p not in schema):
            near = difflib.get_close_matches(key, _keys(SCHEMA) + _keys(scene), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise SceneError(f"unknown scene key {key!r}{hint}")
        if i == len(parts) - 1:
            node[p] = value
        else:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise SceneError(f"scene key {'.'.join(parts[: i + 1])!r} is a value, not a table; cannot set {key!r}")
            node = nxt
            schema = schema[p] if isinstance(schema, dict) else FREE


def _check_keys(scene: Mapping[str, Any], schema: Any = SCHEMA, prefix: str = "") -> None:
    """Unknown keys (a TOML file's typo) are errors naming the key and the nearest valid one."""
    for k, v in scene.items():
        path = f"{prefix}{k}"
        if not isinstance(schema, dict) or k not in schema:
            near = difflib.get_close_matches(path, _keys(SCHEMA), n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise SceneError(f"unknown scene key {path!r}{hint}")
        if isinstance(schema[k], dict):
            if not isinstance(v, dict):
                raise SceneError(f"scene key {path!r} must be a table, got {v!r}")
            _check_keys(v, schema[k], path + ".")
        elif schema[k] is FREE and not isinstance(v, dict):
            raise SceneError(f"scene key {path!r} must be a table, got {v!r}")


def _number(scene: dict[str, Any], key: str, minimum: float = 0.0, strict: bool = True) -> float:
    sect, name = key.split(".")
    v = scene.get(sect, {}).get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (v <= minimum if strict else v < minimum):
        rel = ">" if strict else ">="
        raise SceneError(f"{key} must be a finite number {rel} {minimum:g}{_UNITS.get(key, '')}, got {_given(v)}")
    return float(v)


# A number followed by a unit name ("1e-4 s", "10 kPa"): scene values are plain numbers.
_WITH_UNIT = re.compile(
    r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z\u00b5\u00b0%][\w/^*.\u00b5\u00b0%-]*(?:\s+[A-Za-z\u00b5\u00b0%][\w/^*.\u00b5\u00b0%-]*)?)\s*$"
)


def _unit(v: Any) -> re.Match | None:
    """The match of a number followed by a unit name (not of a number alone, like "1e5")."""
    if not isinstance(v, str):
        return None
    try:
        float(v)
        return None
    except ValueError:
        return _WITH_UNIT.match(v)


_UNITS = {"time.dt": " (a time step)", "time.end": " (a time)", "fluid.density": " (a mass density)", "fluid.viscosity": " (a dynamic viscosity)"}


def _given(v: Any) -> str:
    """``v`` as a message shows it, with what was wrong with it where that is not plain."""
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean, not a number)"
    if isinstance(v, str):
        m = _unit(v)
        if m:
            return (
                f"{v!r} (a number with a unit: values are plain numbers in the scene's unit system, "
                f"write {m.group(1)} without {m.group(2).strip()!r})"
            )
    return repr(v)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v))


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_list(test: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list) and all(test(a) for a in v)


# The expected kind of every scene value (SCHEMA's None keys): a test and what it expects. The
# ranges and lengths that depend on other keys (fluid.cells against fluid.lower, time.end against
# time.dt, ...) are checked by _check_fluid, _check_solid and _check.
VALUE_KINDS: dict[str, tuple] = {
    "description": (lambda v: isinstance(v, str), "a string"),
    "effects": (_is_list(lambda a: isinstance(a, str)), "a list of names"),
    "backend": (lambda v: isinstance(v, str), 'the name of a back end (a string: "skfem" or "dolfinx")'),
    "fluid.lower": (_is_list(_is_number), "2 or 3 finite numbers (a list, one per axis)"),
    "fluid.upper": (_is_list(_is_number), "2 or 3 finite numbers (a list, one per axis)"),
    "fluid.cells": (_is_list(lambda a: _is_int(a) and a > 0), "2 or 3 positive integers (a list, one per axis)"),
    "fluid.order": (lambda v: _is_int(v) and v in (1, 2), "the velocity order 1 or 2 (Q1 or Q2)"),
    "fluid.density": (lambda v: _is_number(v) and v > 0, "a finite number > 0 (a mass density)"),
    "fluid.viscosity": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0 (a dynamic viscosity)"),
    "fluid.scheme": (lambda v: isinstance(v, str), 'the name of a projection scheme (a string: "chorin" or "ipcs")'),
    "fluid.convection_scheme": (lambda v: isinstance(v, str), 'the name of a convection scheme (a string: "euler" or "ab3")'),
    "fluid.convection_form": (lambda v: isinstance(v, str), 'the form of the convection term (a string: "convective" or "skew")'),
    "fluid.solver": (lambda v: isinstance(v, str), 'the name of a linear solver (a string, e.g. "auto")'),
    "fluid.kernels": (lambda v: v in ("lattice", "assembled"), '"lattice" or "assembled" (the dolfinx back end\'s fluid kernels)'),
    "fluid.body_force": (
        _is_list(lambda a: isinstance(a, str) or _is_number(a)),
        "a list of one expression in x, y, z, t (or finite number) per component",
    ),
    "fluid.initial": (
        _is_list(lambda a: isinstance(a, str) or _is_number(a)),
        "a list of one expression in x, y, z (or finite number) per velocity component",
    ),
    "solid.clamped": (_is_list(lambda a: isinstance(a, str)), "a list of boundary part names"),
    "solid.intorder": (lambda v: _is_int(v) and v > 0, "a positive integer (a quadrature order)"),
    "coupling.kernel": (lambda v: isinstance(v, str), 'the name of a delta kernel (a string, e.g. "ib4")'),
    "coupling.integrator": (lambda v: isinstance(v, str), 'the name of an integrator (a string: "euler", "midpoint" or "semi_implicit")'),
    "coupling.load": (lambda v: v in ("adjoint", "mass", "mass_adjoint"), 'the kind of load vector (a string: "adjoint", "mass" or "mass_adjoint")'),
    "time.dt": (lambda v: v == "auto" or (_is_number(v) and v > 0), 'a finite number > 0 (a time step), or "auto"'),
    "time.end": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0 (a time)"),
    "time.stability_check": (lambda v: isinstance(v, str), 'the name of a time-step check (a string, e.g. "refuse" or "warn")'),
    "output.frames": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.every": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.probe_every": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.checkpoint_every": (lambda v: _is_int(v) and v >= 0, "a whole number >= 0"),
    "output.pictures": (
        lambda v: v is True or v is False or isinstance(v, dict),
        "true, false or a table of afsi plot's options (field, times, ...)",
    ),
    **{
        f"units.{k}": (lambda v: isinstance(v, str) and v.strip() != "", "the name of a unit (a string)")
        for k in ("length", "time", "mass", "pressure")
    },
}


# What every scene key means, its default and its unit (SCHEMA's keys, the body's under "solid";
# each of "solids"' bodies has the same keys): the scene-key reference (key_reference,
# docs/scene-keys.md, `afsi scenes --keys`) is generated from these, VALUE_KINDS' kinds and
# ranges and SCHEMA, and a test keeps every key documented. Units are the scene's own
# (`units`): numbers are plain numbers in them.
NONE = "(none)"
KEY_DOCS: dict[str, tuple[str, str, str]] = {
    "description": ("one line: what the scene is (afsi scenes lists it)", NONE, ""),
    "effects": (
        "what the scene simulates: fluid, viscosity, convection, body_force, solid, elasticity, fibres, active, tethers, pressure, "
        "held, driven; what is not listed is neither built nor computed",
        '["fluid", "viscosity", "convection"]',
        "",
    ),
    "backend": ('the finite-element back end: "skfem" (one process) or "dolfinx" (MPI)', '"skfem"', ""),
    "fluid.lower": ("the box's lower corner", NONE, "length"),
    "fluid.upper": ("the box's upper corner", NONE, "length"),
    "fluid.cells": ("the box's cells per axis (the velocity lattice has order x cells + 1 nodes per axis)", NONE, ""),
    "fluid.order": ("the velocity's element order: 2 (Q2/Q1, the paper's) or 1 (tests of the machinery only)", "2", ""),
    "fluid.density": ("the fluid's density", NONE, "mass / length^d"),
    "fluid.viscosity": ("the fluid's dynamic viscosity (0: inviscid)", NONE, "mass / (length time)"),
    "fluid.scheme": ('the projection: "chorin" (the AFSI paper\'s) or "ipcs"', '"chorin"', ""),
    "fluid.convection_scheme": ('the explicit convection: "euler" or "ab3" (Adams-Bashforth 3: a CFL limit without the viscosity)', '"euler"', ""),
    "fluid.convection_form": ('"convective" ((u . grad) u, v) or "skew" (neither makes nor takes energy)', '"convective"', ""),
    "fluid.solver": ('the linear solver: "auto" (fast diagonalization), the back end\'s others (docs/numerics.md)', '"auto"', ""),
    "fluid.kernels": ('the dolfinx back end\'s fluid: "lattice" (split in slabs over the ranks) or "assembled" (UFL, PETSc)', '"lattice"', ""),
    "fluid.boundary": (
        'each face\'s condition (x-, x+, y-, y+, z-, z+): "noslip", "traction" (traction free, pressure 0) or '
        "{velocity = [one expression in x, y, z, t per component]}",
        "every face needs one",
        "length / time",
    ),
    "fluid.body_force": (
        "a body force per component, an expression in x, y, z, t or a number (with the effect body_force)",
        NONE,
        "force / length^d",
    ),
    "fluid.initial": ("the initial velocity per component, an expression in x, y, z or a number", "at rest", "length / time"),
    "solid.mesh": (
        "the body's mesh: {kind = rectangle | box | disc | valve_leaflets | land_beam | ventricle | file, and the builder's "
        'arguments}; subdomains = {NAME = "condition in x, y, z"} names element sets',
        NONE,
        "length",
    ),
    "solid.material": (
        "the strain energy: {name = neo_hookean | neo_hookean_penalty | saint_venant_kirchhoff | guccione | holzapfel_ogden | "
        "valve_fibre, and its parameters (each within its range)}, or one such table per subdomain; none: a rigid body",
        NONE,
        "pressure (the moduli)",
    ),
    "solid.fibres": (
        "fibre fields by name: a vector, {SUBDOMAIN = vector}, (2D) {angle = degrees, mirrored = [subdomains]}, or on the ventricle "
        '{rule = "helix", endo = 90, epi = -90, part = "fibre" | "sheet" | "normal"}',
        NONE,
        "",
    ),
    "solid.active": ("an active stress along a fibre: {tension = a number or an expression in t, x, y, z, fibre = NAME}", NONE, "pressure"),
    "solid.tethers": ("springs to the reference position: {BOUNDARY_PART = stiffness per area}", NONE, "pressure / length"),
    "solid.pressure": ("follower pressures: {BOUNDARY_PART = a number or an expression in t}", NONE, "pressure"),
    "solid.volumetric": (
        'near incompressibility by the mean dilatation: {kappa = bulk modulus > 0, penalty = "log" | "quadratic" | "simo_taylor"}',
        NONE,
        "pressure",
    ),
    "solid.initial": ("an affine start: {center = [...], stretch = [one factor > 0 per axis]}", "the reference shape", "length"),
    "solid.clamped": ("boundary parts held fixed (quasi-static scenes)", "[]", ""),
    "solid.intorder": ("the quadrature order of the solid's integrals", "2 x the element order", ""),
    "solid.held": ("held in place by a penalty: {kappa = stiffness per area, subdomains = [...]}", NONE, "pressure / length^2"),
    "solid.driven": ("driven along a path by a penalty: {kappa = ..., position = [expressions in x, y, z, t], subdomains = [...]}", NONE, "length"),
    "solid.forces": (
        "the force on the body, reported: {about = [point], coefficients = {density, speed, length}, published = {...}}",
        NONE,
        "force",
    ),
    "solids": ("several bodies: NAME = a table of the solid's keys, one per body", NONE, ""),
    "coupling.kernel": ("the delta kernel: linear, ib3, ib4 (Peskin's), ib6, bspline3, bspline4", '"ib4"', ""),
    "coupling.integrator": ('the coupled time step: "euler" (the AFSI code\'s), "midpoint" (IBAMR\'s), "semi_implicit"', '"euler"', ""),
    "coupling.load": ('the fluid\'s load vector: "mass" (the AFSI code\'s), "adjoint" or "mass_adjoint" (docs/coupling.md)', '"mass"', ""),
    "probes": (
        "recorded every output.probe_every steps: NAME = {point = [...]} (a solid point, body = NAME with several), {velocity = [...]}, "
        '{pressure = [...] or "CAVITY"}, {cavity = PART, closed_by = PART, period = T}',
        NONE,
        "length",
    ),
    "reference": ("published curves drawn over the probes: {PROBE_COLUMN = [names of packaged data sets]}", NONE, ""),
    "time.dt": ('the time step, or "auto" (from the estimated stability limits); quasi-static: the load increment', NONE, "time"),
    "time.end": ("the time to run to (quasi-static: the load factor 1 at end)", NONE, "time"),
    "time.stability_check": ('a time step past the estimated limits: "refuse" (an error) or "warn"', '"refuse"', ""),
    "output.frames": ("how many time-series frames (0: none)", "20", ""),
    "output.every": ("a frame every so many steps (in place of frames)", "from frames", ""),
    "output.probe_every": ("probes every so many steps", "1", ""),
    "output.checkpoint_every": ("a checkpoint every so many steps", "a tenth of the run", ""),
    "output.pictures": ("pictures drawn at the end: true, false or a table of afsi plot's options (field, times, slice, ...)", NONE, ""),
    "units.length": ("the name of the length unit, for pictures and plots", NONE, ""),
    "units.time": ("the name of the time unit", NONE, ""),
    "units.mass": ("the name of the mass unit", NONE, ""),
    "units.pressure": ("the name of the pressure unit", NONE, ""),
    "accuracy": ("afsi accuracy: the error measure and its reference (exact, published, finest)", NONE, ""),
}


def _schema_keys(schema: Any = SCHEMA, prefix: str = "") -> list[str]:
    """Every key of SCHEMA (the values' and the tables' of the scene's own keys), in order."""
    out = []
    for k, v in schema.items():
        if isinstance(v, dict):
            out += _schema_keys(v, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}")
    return out


def key_reference() -> str:
    """The reference of every scene key (Markdown): meaning, kind and range, default, unit,
    generated from :data:`SCHEMA`, :data:`VALUE_KINDS` and :data:`KEY_DOCS` (a key without a
    meaning is a KeyError)."""
    lines = [
        "# Scene keys",
        "",
        "Every key a scene file may have, generated from the scene schema (`afsi scenes --keys`; the loader",
        "checks each value's kind and range). Numbers are in the scene's units (`units`); `d` is the box's",
        "dimension. Each body of `solids` has the keys of `solid`.",
        "",
    ]
    sections: dict[str, list[str]] = {"": []}  # the top-level values first, then each table
    for key in _schema_keys():
        sections.setdefault(key.split(".")[0] if "." in key else "", []).append(key)
    for top, keys in sections.items():
        lines += ["", f"## {'[' + top + ']' if top else 'top level'}", "", "| key | meaning | kind | default | unit |", "|---|---|---|---|---|"]
        for key in keys:
            meaning, default, unit = KEY_DOCS[key]
            kind = VALUE_KINDS[key][1] if key in VALUE_KINDS else "a table"
            lines.append(f"| `{key}` | {meaning} | {kind} | {default} | {unit} |")
    return "\n".join(lines).replace("\n\n\n", "\n\n") + "\n"


def _check_values(scene: Mapping[str, Any]) -> None:
    """Every value the scene gives has its key's kind (:data:`VALUE_KINDS`); numbers anywhere in
    the solid's tables (material parameters, tethers, pressures, ...) are finite."""
    for key, (test, expected) in VALUE_KINDS.items():
        node: Any = scene
        for p in key.split("."):
            node = node.get(p) if isinstance(node, dict) else None
        if node is not None and not test(node):
            raise SceneError(f"{key} must be {expected}, got {_given(node)}")
    for key, solid in body_tables(scene):
        for table in ("mesh", "tethers", "pressure", "volumetric", "initial", "fibres"):
            sub = solid.get(table) if isinstance(solid, dict) else None
            if isinstance(sub, dict):
                _check_finite(sub, f"{key}.{table}", numbers_only=table == "tethers")
        material = solid.get("material") if isinstance(solid, dict) else None
        tables = [(f"{key}.material", material)]
        if isinstance(material, dict) and by_subdomain(material):  # one material per subdomain: {subdomain = {name = ..., ...}, ...}
            tables = [(f"{key}.material.{part}", m) for part, m in material.items()]
        for mkey, mat in tables:
            for k, v in mat.items() if isinstance(mat, dict) else ():
                # every parameter is a number (the options are names: strings)
                if k != "name" and (isinstance(v, bool) or (isinstance(v, float) and not np.isfinite(v)) or _unit(v) or isinstance(v, (list, dict))):
                    raise SceneError(f"{mkey}: parameter {k!r} ({mkey}.{k}) must be a finite number, got {_given(v)}")
        for k in ("clamped", "intorder"):
            test, expected = VALUE_KINDS[f"solid.{k}"]
            if key != "solid" and isinstance(solid, dict) and solid.get(k) is not None and not test(solid[k]):
                raise SceneError(f"{key}.{k} must be {expected}, got {_given(solid[k])}")
    for name, p in (scene.get("probes") or {}).items():
        if not isinstance(p, dict):
            raise SceneError(f"probes.{name} must be a table {{point = [...]}} or {{velocity = [...]}}, got {_given(p)}")
        _check_finite(p, f"probes.{name}")


def _check_finite(node: Any, key: str, numbers_only: bool = False) -> None:
    """No boolean where a number is wanted, no nan or inf, no number with a unit, under ``key``."""
    pressure = ".pressure" in key and key.startswith("solid")
    what = "a finite number or an expression in t" if pressure else "a finite number"
    if isinstance(node, dict):
        for k, v in node.items():
            _check_finite(v, f"{key}.{k}", numbers_only)
    elif isinstance(node, list):
        for v in node:
            if isinstance(v, (dict, list)):
                _check_finite(v, key, numbers_only)
            elif (isinstance(v, float) and not np.isfinite(v)) or _unit(v):
                raise SceneError(f"{key} must hold finite numbers, got {_given(node)} ({_given(v)} in it)")
    elif isinstance(node, float) and not np.isfinite(node):
        raise SceneError(f"{key} must be {what}, got {node!r}")
    elif isinstance(node, bool) and numbers_only:
        raise SceneError(f"{key} must be {what}, got {_given(node)}")
    elif (numbers_only or pressure) and _unit(node):
        raise SceneError(f"{key} must be {what}, got {_given(node)}")


def resolve(name_or_path: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The complete, checked scene. Errors in a TOML file name the key and its line."""
    scene = _load(name_or_path)
    try:
        _check_keys(scene)
        for key, value in (overrides or {}).items():
            _set(scene, key, value)
        if overrides:
            _check_keys(scene)  # an override may set a whole table
        _check(scene)
    except SceneError as e:
        raise SceneError(_with_line(str(e), name_or_path)) from None
    return scene


def _check(scene: dict[str, Any]) -> None:
    _check_values(scene)
    effects = scene.get("effects", ["fluid", "viscosity", "convection"])
    if not isinstance(effects, list) or not all(isinstance(e, str) for e in effects):
        raise SceneError(f"effects must be a list of names, got {effects!r}")
    if "fluid" in effects:
        _check_fluid(scene)
    if "solid" in effects:
        _check_bodies(scene)
    if scene.get("time", {}).get("dt") == "auto":  # the step is chosen once the scene is built
        _number(scene, "time.end", strict=False)
    elif _number(scene, "time.dt") and _number(scene, "time.end", strict=False) < scene["time"]["dt"]:
        raise SceneError(f"time.end ({scene['time']['end']}) must be at least time.dt ({scene['time']['dt']})")
    for key in ("frames", "every", "probe_every", "checkpoint_every"):
        v = scene.get("output", {}).get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise SceneError(f"output.{key} must be a whole number >= 0, got {v!r}")


def _with_line(message: str, name_or_path: str) -> str:
    """``message`` with the scene file's line of the key it names (for scene files)."""
    if name_or_path in BUILTIN or not os.path.exists(name_or_path) or "line " in message:
        return message
    m = re.search(r"'?\b((?:" + "|".join(SCHEMA) + r")(?:\.[\w+-]+)*)", message)
    if not m:
        return f"{name_or_path}: {message}"
    parts = m.group(1).split(".")
    try:
        with open(name_or_path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return message
    # The key's line: the longest prefix of the key that a line defines ("name =" under its
    # table header, a dotted key, or the header "[a.b]" itself).
    table, best, best_len = [], None, 0
    for no, text in enumerate(lines, start=1):
        t = text.strip()
        h = re.match(r"^\[\s*([^\]]+?)\s*\]$", t)
        if h:
            table = [x.strip().strip('"') for x in h.group(1).split(".")]
            defined = table
        else:
            kv = re.match(r'^("?[\w+-]+"?(?:\s*\.\s*"?[\w+-]+"?)*)\s*=', t)
            if not kv:
                continue
            defined = table + [x.strip().strip('"') for x in kv.group(1).split(".")]
        n = len(defined)
        if defined == parts[:n] and n > best_len:
            best, best_len = no, n
    return f"{name_or_path}, line {best}: {message}" if best else f"{name_or_path}: {message}"


def _check_fluid(scene: dict[str, Any]) -> None:
    fluid = scene.get("fluid")
    if not isinstance(fluid, dict):
        raise SceneError("scene needs a [fluid] table")
    lower, upper, cells = fluid.get("lower"), fluid.get("upper"), fluid.get("cells")
    dim = len(cells) if isinstance(cells, list) else 0
    if not isinstance(cells, list) or dim not in (2, 3) or not all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in cells):
        raise SceneError(f"fluid.cells must be 2 or 3 positive integers, got {cells!r}")
    for k, v in (("fluid.lower", lower), ("fluid.upper", upper)):
        if not isinstance(v, list) or len(v) != dim or not all(isinstance(a, (int, float)) and np.isfinite(a) for a in v):
            raise SceneError(f"{k} must be {dim} finite numbers (as many as fluid.cells), got {v!r}")
    assert isinstance(lower, list) and isinstance(upper, list)  # (checked just above)
    if any(hi <= lo for lo, hi in zip(lower, upper)):
        raise SceneError(f"fluid.upper must exceed fluid.lower on every axis, got {lower} and {upper}")
    _number(scene, "fluid.density")
    _number(scene, "fluid.viscosity", strict=False)


def by_subdomain(material: Any) -> bool:
    """Whether a body's ``material`` table gives one material per subdomain
    (``{SUBDOMAIN = {name = ..., ...}, ...}``) rather than one (``{name = ..., ...}``)."""
    return isinstance(material, dict) and bool(material) and "name" not in material and all(isinstance(v, dict) for v in material.values())


def body_tables(scene: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """The scene's bodies as ``(key, table)``: ``("solid", scene.solid)``, or one
    ``("solids.NAME", table)`` per body of ``solids``."""
    if isinstance(scene.get("solids"), dict):
        return [(f"solids.{name}", t) for name, t in scene["solids"].items()]
    return [("solid", scene["solid"])] if "solid" in scene else []


def _check_bodies(scene: dict[str, Any]) -> None:
    if "solid" in scene and "solids" in scene:
        raise SceneError("give one body as [solid] or several as [solids.NAME], not both")
    if "solids" in scene:
        if not scene["solids"]:
            raise SceneError("solids is empty: give each body as [solids.NAME]")
        for key, t in body_tables(scene):
            if not isinstance(t, dict):
                raise SceneError(f"{key} must be a table (a body: mesh, material, ...), got {t!r}")
            for k in t:
                if k not in BODY:
                    near = difflib.get_close_matches(k, BODY, n=1)
                    hint = f"; did you mean {key}.{near[0]!r}?" if near else ""
                    raise SceneError(f"unknown scene key {key}.{k!r}{hint}")
                if BODY[k] is FREE and not isinstance(t[k], dict):
                    raise SceneError(f"scene key {key}.{k!r} must be a table, got {t[k]!r}")
    if not body_tables(scene):
        raise SceneError("scene needs a [solid] table (or several bodies as [solids.NAME])")
    for key, solid in body_tables(scene):
        _check_solid(solid, key)


def _check_solid(solid: Any, key: str = "solid") -> None:
    if not isinstance(solid, dict):
        raise SceneError(f"scene needs a [{key}] table")
    if not isinstance(solid.get("mesh"), dict):
        raise SceneError(f"{key}.mesh must be a table, got {solid.get('mesh')!r}")
    if "material" in solid or not ("held" in solid or "driven" in solid):
        if not isinstance(solid.get("material"), dict):
            raise SceneError(f"{key}.material must be a table, got {solid.get('material')!r} (a body without a material must be held or driven)")
        if by_subdomain(solid["material"]):
            for part, m in solid["material"].items():
                if "name" not in m:
                    raise SceneError(f"{key}.material.{part}.name is missing (the name of subdomain {part}'s material)")
        elif "name" not in solid["material"]:
            raise SceneError(f"{key}.material.name is missing (the material's name; or one table per subdomain, {{SUBDOMAIN = {{name = ...}}}})")
    for part_key in ("pressure", "tethers"):
        for part, v in solid.get(part_key, {}).items():
            if part_key == "pressure" and isinstance(v, str):
                scalar_expression(v, f"{key}.pressure.{part}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                what = "a finite number or an expression in t" if part_key == "pressure" else "a finite number"
                raise SceneError(f"{key}.{part_key}.{part} must be {what}, got {v!r}")
    if not isinstance(solid.get("clamped", []), list):
        raise SceneError(f"{key}.clamped must be a list of boundary parts, got {solid.get('clamped')!r}")


# -- scene text: --set values and scenes as TOML ------------------------------------------------


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (numbers, booleans, arrays, quoted strings), else the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` (the ``--set`` arguments) as overrides for :func:`resolve`."""
    out = {}
    for p in pairs:
        key, sep, text = p.partition("=")
        if not sep or not key:
            raise SceneError(f"--set needs key=value, got {p!r}")
        out[key.strip()] = parse_value(text.strip())
    return out


def toml_value(v: Any) -> str:
    """A scene value as TOML text."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return ("-" if v < 0 else "") + ("nan" if math.isnan(v) else "inf")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(a) for a in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {toml_value(a)}" for k, a in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} to TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and "-" not in k[-1:] else json.dumps(k)


def scene_toml(scene: dict[str, Any], name: str | None = None) -> str:
    """A scene as a TOML file (the input format of ``afsi run FILE``): values first, tables as
    ``[a.b]`` sections, tables of values only one level down as inline tables."""
    lines = [f"# afsi scene{f' {name!r}' if name else ''}: {scene.get('description', '')}", "# run: afsi run FILE.toml --out DIR", ""]

    def table(d: dict[str, Any], path: list[str]) -> None:
        inline = {
            k: v for k, v in d.items() if not isinstance(v, dict) or (path and not any(isinstance(a, dict) for a in v.values()) and len(path) >= 2)
        }
        if path and inline:
            lines.append(f"[{'.'.join(_toml_key(p) for p in path)}]")
        for k, v in inline.items():
            lines.append(f"{_toml_key(k)} = {toml_value(v)}")
        if inline:
            lines.append("")
        for k, v in d.items():
            if k not in inline:
                table(v, path + [k])

    table(scene, [])
    return "\n".join(lines)
