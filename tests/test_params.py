import math

import pytest

from flexarm_drake.model.params import ArmParameters


def test_default_is_set_3():
    assert ArmParameters() == ArmParameters.from_set(3)


@pytest.mark.parametrize(
    "n, m1, l1, r1, inertia",
    [(1, 1.0, 1.0, 0.5, 0.33), (2, 2.0, 1.5, 0.75, 1.5), (3, 1.5, 2.0, 1.0, 2.0)],
)
def test_sets_match_the_seed_table(n, m1, l1, r1, inertia):
    p = ArmParameters.from_set(n)
    assert (p.m1, p.m2, p.l1, p.l2, p.r1, p.r2, p.I1, p.I2) == (
        m1,
        m1,
        l1,
        l1,
        r1,
        r1,
        inertia,
        inertia,
    )
    assert (p.g, p.f1, p.f2) == (9.81, 0.1, 0.1)


def test_frozen():
    with pytest.raises(AttributeError):
        ArmParameters().m1 = 2.0


@pytest.mark.parametrize("n", [0, 4, "3", 3.0, True])
def test_unknown_set(n):
    with pytest.raises(ValueError, match="parameter set"):
        ArmParameters.from_set(n)


@pytest.mark.parametrize(
    "field, value",
    [
        ("m1", 0.0),
        ("m2", -1.0),
        ("l1", 0.0),
        ("l2", -2.0),
        ("I1", 0.0),
        ("I2", -1.0),
        ("g", 0.0),
        ("f1", -0.1),
        ("f2", -1e-9),
        ("r1", -0.5),
        ("m1", math.nan),
        ("g", math.inf),
        ("I2", "2"),
        ("l1", None),
    ],
)
def test_invalid_field_is_named(field, value):
    with pytest.raises(ValueError, match=f"ArmParameters.{field}"):
        ArmParameters(**{field: value})


def test_centre_of_mass_beyond_link_end():
    with pytest.raises(ValueError, match="r2 must not exceed l2"):
        ArmParameters(r2=2.5)
    ArmParameters(r1=0.0, r2=2.0)  # on the joint and at the tip are both fine


def test_replace_validates():
    assert ArmParameters().replace(m1=3.0).m1 == 3.0
    with pytest.raises(ValueError, match="m1"):
        ArmParameters().replace(m1=-3.0)
