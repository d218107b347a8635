"""afsi: immersed-boundary fluid-structure interaction for soft, large-deforming solids.

The coupling core (background lattice, DoF maps, delta kernels, spreading and interpolation)
is in Rust and reached through :mod:`afsi.core`.
"""

from afsi import core
from afsi.run import Simulation

__all__ = ["Simulation", "core", "__version__"]
__version__ = "0.1.0"
