"""Physical parameters of the flexible arm: `ArmParameters`, the eleven numbers of the
report's parameter table (set 3 by default, `ArmParameters.from_set(n)` for the three
sets), and `check_params`, the check of every ``params`` argument (None meaning set 3).
"""

from __future__ import annotations

import dataclasses
import numbers
import typing
from collections.abc import Iterable
from typing import Any

from flexarm_drake.checks import check_number

DEFAULT_PARAMETER_SET = 3


class ParameterValues(typing.NamedTuple):
    """The parameters as unchecked values of any scalar type: a plant's numeric
    parameter vector read by field name, taken by `model_coefficients`."""

    m1: Any
    m2: Any
    l1: Any
    l2: Any
    r1: Any
    r2: Any
    I1: Any
    I2: Any
    g: Any
    f1: Any
    f2: Any


# The field order of ArmParameters: the layout of the plant's numeric parameter vector.
PARAMETER_NAMES = ParameterValues._fields


@dataclasses.dataclass(frozen=True)
class ArmParameters:
    """Parameters of the two-link arm (SI units; the defaults are the report's set 3).

    Attributes
    ----------
    m1, m2 : float
        Link masses [kg].
    l1, l2 : float
        Link lengths [m].
    r1, r2 : float
        Distance from each link's joint to its centre of mass [m], 0 <= r_i <= l_i.
    I1, I2 : float
        Moment of inertia of each link about its centre of mass [kg m^2].
    g : float
        Gravitational acceleration [m/s^2].
    f1, f2 : float
        Viscous friction coefficient of each joint [N m s/rad].

    ValueError, naming the field, if a value is not finite and real, a mass, length,
    inertia or g is not > 0, a friction or r_i is < 0, or r_i > l_i.
    """

    m1: float = 1.5
    m2: float = 1.5
    l1: float = 2.0
    l2: float = 2.0
    r1: float = 1.0
    r2: float = 1.0
    I1: float = 2.0
    I2: float = 2.0
    g: float = 9.81
    f1: float = 0.1
    f2: float = 0.1

    def __post_init__(self):
        for name in PARAMETER_NAMES:
            label, value = f"ArmParameters.{name}", getattr(self, name)
            if name in ("f1", "f2", "r1", "r2"):
                object.__setattr__(self, name, check_number(value, label, at_least=0.0))
            else:
                object.__setattr__(self, name, check_number(value, label, above=0.0))
        for r, l in (("r1", "l1"), ("r2", "l2")):
            if getattr(self, r) > getattr(self, l):
                raise ValueError(
                    f"ArmParameters.{r} must not exceed {l} (the centre of mass lies on "
                    f"the link); got {r}={getattr(self, r)!r} > {l}={getattr(self, l)!r}"
                )

    @classmethod
    def from_set(cls, n: int) -> ArmParameters:
        """Return parameter set ``n`` (1, 2 or 3) of the report's table."""
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n not in (1, 2, 3):
            raise ValueError(f"parameter set must be one of [1, 2, 3]; got {n!r}")
        return cls(**_OTHER_SETS[n]) if n in _OTHER_SETS else cls()

    def replace(self, **changes: float) -> ArmParameters:
        """Return a copy with some fields changed (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def as_vector(self) -> tuple[float, ...]:
        """The values in `PARAMETER_NAMES` order (the plant's numeric parameter)."""
        return tuple(getattr(self, name) for name in PARAMETER_NAMES)

    @classmethod
    def from_vector(cls, values: Iterable[float]) -> ArmParameters:
        """The parameters from eleven values in `PARAMETER_NAMES` order (checked)."""
        values = [float(value) for value in values]
        if len(values) != len(PARAMETER_NAMES):
            raise ValueError(
                f"expected {len(PARAMETER_NAMES)} parameter values {PARAMETER_NAMES}; "
                f"got {len(values)}"
            )
        return cls(**dict(zip(PARAMETER_NAMES, values)))

    def as_dict(self) -> dict[str, float]:
        """Return the parameters as a plain dict of floats (for saving and reports)."""
        return dataclasses.asdict(self)


def check_params(params: object, name: str = "params") -> ArmParameters:
    """Return ``params`` (None: set 3); ValueError naming ``name`` unless an `ArmParameters`."""
    if params is None:
        return ArmParameters()
    if not isinstance(params, ArmParameters):
        raise ValueError(f"{name} must be an ArmParameters or None; got {type(params).__name__}")
    return params


# Sets 1 and 2 of the report's Table 1 (Figure 1.2), SI units; g, f1 and f2 as set 3's.
_OTHER_SETS = {
    1: dict(m1=1.0, m2=1.0, l1=1.0, l2=1.0, r1=0.5, r2=0.5, I1=0.33, I2=0.33),
    2: dict(m1=2.0, m2=2.0, l1=1.5, l2=1.5, r1=0.75, r2=0.75, I1=1.5, I2=1.5),
}
