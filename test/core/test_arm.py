"""Physics of the two-link arm, checked against independent facts."""

from __future__ import annotations

import numpy as np
import pytest

from delay_control.core.arm import (
    ArmParams,
    Disturbance,
    coriolis_matrix,
    forward_dynamics,
    friction,
    inverse_inertia,
    kinetic_energy,
    mass_matrix,
    mass_matrix_dot,
)
from delay_control.core.errors import ConfigError
from delay_control.core.integrate import integrate_hold

ARM = ArmParams()
GRID = np.stack(np.meshgrid(np.linspace(-np.pi, np.pi, 25), np.linspace(-np.pi, np.pi, 25)), axis=-1).reshape(-1, 2)


def test_mass_matrix_symmetric_positive_definite() -> None:
    m = mass_matrix(ARM, GRID)
    assert np.array_equal(m, np.swapaxes(m, -1, -2))
    eig = np.linalg.eigvalsh(m)
    assert eig.min() > 0.0
    # the paper's constants: M(q2 = 0) = [[p1 + 2 p3, p2 + p3], [p2 + p3, p2]]
    np.testing.assert_allclose(mass_matrix(ARM, [0.0, 0.0]), [[3.957, 0.438], [0.438, 0.196]])


def test_mdot_minus_two_vm_is_skew_symmetric() -> None:
    rng = np.random.default_rng(1)
    dq = rng.normal(size=GRID.shape) * 3
    s = mass_matrix_dot(ARM, GRID, dq) - 2 * coriolis_matrix(ARM, GRID, dq)
    np.testing.assert_allclose(s, -np.swapaxes(s, -1, -2), atol=1e-14)


def test_mass_matrix_dot_matches_finite_difference() -> None:
    q = np.array([0.3, -0.7])
    dq = np.array([1.1, 2.3])
    eps = 1e-6
    fd = (mass_matrix(ARM, q + eps * dq) - mass_matrix(ARM, q - eps * dq)) / (2 * eps)
    np.testing.assert_allclose(mass_matrix_dot(ARM, q, dq), fd, atol=1e-8)


def test_forward_dynamics_solves_the_equation_of_motion() -> None:
    rng = np.random.default_rng(2)
    q = rng.uniform(-3, 3, size=(50, 2))
    dq = rng.normal(size=(50, 2)) * 2
    u = rng.normal(size=(50, 2)) * 20
    d = rng.normal(size=(50, 2))
    ddq = forward_dynamics(ARM, q, dq, u, d)
    lhs = np.einsum('nij,nj->ni', mass_matrix(ARM, q), ddq)
    rhs = u - d - np.einsum('nij,nj->ni', coriolis_matrix(ARM, q, dq), dq) - friction(ARM, dq)
    np.testing.assert_allclose(lhs, rhs, atol=1e-10)


def test_inverse_inertia_is_the_inverse() -> None:
    for q2 in np.linspace(-3, 3, 13):
        i11, i12, i22 = inverse_inertia(ARM.p1, ARM.p2, ARM.p3, q2)
        inv = np.array([[i11, i12], [i12, i22]])
        np.testing.assert_allclose(inv @ mass_matrix(ARM, [0.0, q2]), np.eye(2), atol=1e-12)


def test_energy_is_conserved_without_friction_or_input() -> None:
    arm = ARM.frictionless()
    x0 = [0.2, -0.4, 1.5, -2.0]
    xs = integrate_hold(arm, x0, np.zeros((10_000, 2)), 1e-3)
    e = kinetic_energy(arm, xs[:, :2], xs[:, 2:])
    assert e[0] > 1.0
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-9
    # and something did happen: the arm moved through a large angle
    assert abs(xs[-1, 0] - xs[0, 0]) > 1.0


def test_friction_never_adds_energy() -> None:
    xs = integrate_hold(ARM, [0.0, 0.0, 2.0, -3.0], np.zeros((5_000, 2)), 1e-3)
    e = kinetic_energy(ARM, xs[:, :2], xs[:, 2:])
    assert np.all(np.diff(e) <= 1e-12)
    assert e[-1] < 1e-3 * e[0]


def test_power_balance_with_input() -> None:
    """dE/dt = dq . (u - F(dq)) without a disturbance (no gravity on this arm)."""
    arm = ARM
    h = 1e-4
    u = np.array([12.0, -3.0])
    xs = integrate_hold(arm, [0.1, 0.2, 0.5, -0.5], np.tile(u, (2_000, 1)), h)
    e = kinetic_energy(arm, xs[:, :2], xs[:, 2:])
    dq = xs[:, 2:]
    power = np.einsum('ni,ni->n', dq, u - friction(arm, dq))
    work = np.sum((power[1:] + power[:-1]) / 2) * h
    assert e[-1] - e[0] == pytest.approx(work, rel=1e-6)


def test_disturbance_enters_as_a_torque() -> None:
    dist = Disturbance(amplitude=(5.0, 1.0), frequency=(0.0, 0.0), phase=(np.pi / 2, np.pi / 2))
    a = integrate_hold(ARM, [0, 0, 0, 0], np.zeros((100, 2)), 1e-3, disturbance=dist)
    b = integrate_hold(ARM, [0, 0, 0, 0], np.tile([-5.0, -1.0], (100, 1)), 1e-3)
    np.testing.assert_allclose(a, b, atol=1e-14)


@pytest.mark.parametrize(
    ('kwargs', 'name'),
    [({'p1': -1.0}, 'p1'), ({'p2': float('nan')}, 'p2'), ({'p1': 0.1}, 'positive definite'), ({'fd': (1.0,)}, 'fd')],
)
def test_bad_arm_parameters_are_refused(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        ArmParams(**kwargs)  # type: ignore[arg-type]
