"""The WGS-84 ellipsoid: the one place its constants are written.

Values from NIMA TR8350.2 (3rd ed.), table 3.1: a = 6378137 m,
1/f = 298.257223563.
"""

from __future__ import annotations

from dataclasses import dataclass
import math


@dataclass(frozen=True)
class Ellipsoid:
    """An oblate ellipsoid of revolution.

    Parameters
    ----------
    a : float
        Semi-major axis, m.
    inv_f : float
        Inverse flattening 1/f.
    """

    a: float
    inv_f: float

    @property
    def f(self) -> float:
        """Flattening."""
        return 1.0 / self.inv_f

    @property
    def b(self) -> float:
        """Semi-minor (polar) axis, m."""
        return self.a * (1.0 - self.f)

    @property
    def e2(self) -> float:
        """First eccentricity squared, e² = f (2 − f)."""
        return self.f * (2.0 - self.f)

    @property
    def ep2(self) -> float:
        """Second eccentricity squared, e′² = e² / (1 − e²)."""
        return self.e2 / (1.0 - self.e2)


WGS84 = Ellipsoid(a=6378137.0, inv_f=298.257223563)

#: Convenience module-level constants of WGS-84 (metres, dimensionless).
A: float = WGS84.a
B: float = WGS84.b
F: float = WGS84.f
E2: float = WGS84.e2
EP2: float = WGS84.ep2
ONE_MINUS_E2: float = 1.0 - E2
SQRT_ONE_MINUS_E2: float = math.sqrt(1.0 - E2)
