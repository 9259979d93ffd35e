import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_teleop.guidance import acceleration_to_attitude, double_integrator, pd_feedforward
from mpc_teleop.params import GuidanceParams, VehicleParams
from mpc_teleop.state import rotation

G = GuidanceParams()
V = VehicleParams()


def test_eq8_double_integrator_matrices():
    a, b = double_integrator(0.1)
    x = np.array([1.0, 2.0, 3.0, 0.5, -1.0, 0.0])
    u = np.array([2.0, 0.0, -1.0])
    x1 = a @ x + b @ u
    # xi + ts v + ts^2/2 u ; v + ts u
    assert np.allclose(x1[:3], [1.0 + 0.05 + 0.01, 2.0 - 0.1, 3.0 - 0.005])
    assert np.allclose(x1[3:], [0.7, -1.0, -0.1])


def test_eq9_pd_feedforward_by_hand():
    u = pd_feedforward(
        np.array([1.0, 0.0, 2.0]),
        np.array([0.5, 0.0, 0.0]),
        np.array([0.1, 0.0, 0.0]),
        np.array([0.8, 0.1, 2.0]),
        np.array([0.4, 0.0, 0.1]),
        G,
    )
    # x: 0.1 + 2.6 * 0.1 + 2.0 * 0.2 = 0.76; y: 2.6 * 0 + 2.0 * -0.1 = -0.2; z: 3.0 * -0.1 + 3.0 * 0 = -0.3
    assert np.allclose(u, [0.76, -0.2, -0.3])


def test_saturation_keeps_direction():
    u = pd_feedforward(np.array([100.0, 100.0, 100.0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), G)
    assert np.hypot(u[0], u[1]) == pytest.approx(G.max_horizontal_acceleration)
    assert u[0] == pytest.approx(u[1]) and u[2] == pytest.approx(G.max_vertical_acceleration)


def test_hover_and_sign_conventions():
    t, r, p = acceleration_to_attitude(np.zeros(3), 0.3, V, G)
    assert t == pytest.approx(V.mass * V.gravity) and r == pytest.approx(0) and p == pytest.approx(0)
    # ENU/FLU: accelerating forward (+x at yaw 0) pitches the nose down (positive pitch)
    _, r, p = acceleration_to_attitude(np.array([1.0, 0, 0]), 0.0, V, G)
    assert p > 0 and r == pytest.approx(0)
    # accelerating to the left (+y at yaw 0) rolls the right side up (negative roll)
    _, r, p = acceleration_to_attitude(np.array([0, 1.0, 0]), 0.0, V, G)
    assert r < 0 and p == pytest.approx(0)
    # facing +y (yaw 90 deg), accelerating along +y is forward: pitch again
    _, r, p = acceleration_to_attitude(np.array([0, 1.0, 0]), np.pi / 2, V, G)
    assert p > 0 and r == pytest.approx(0, abs=1e-12)


@settings(max_examples=200, derandomize=True)
@given(
    st.floats(-3, 3),
    st.floats(-3, 3),
    st.floats(-2.5, 2.5),
    st.floats(-np.pi, np.pi),
)
def test_thrust_and_attitude_realise_the_acceleration(ax, ay, az, yaw):
    """Eq. (7): (T/m) R e3 - g e3 = u whenever the tilt and thrust bounds are not active."""
    u = np.array([ax, ay, az])
    t, r, p = acceleration_to_attitude(u, yaw, V, G)
    got = t / V.mass * rotation(r, p, yaw)[:, 2] - np.array([0, 0, V.gravity])
    tilt = np.arccos(np.clip(rotation(r, p, yaw)[2, 2], -1, 1))
    if abs(r) < G.max_tilt - 1e-9 and abs(p) < G.max_tilt - 1e-9 and t < V.max_thrust:
        assert np.allclose(got, u, atol=1e-9)
    assert np.isfinite([t, r, p]).all() and tilt <= np.sqrt(2) * G.max_tilt + 1e-9


def test_plain_hypot_is_numpys_bit_for_bit():
    from mpc_teleop.guidance import _hypot

    rng = np.random.default_rng(2)
    for scale in (1e-310, 1e-8, 1.0, 1e6, 1e200, 1e307):
        x, y = rng.normal(0.0, scale, 20000), rng.normal(0.0, scale, 20000)
        want = np.hypot(x, y)
        got = np.array([_hypot(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)])
        assert np.array_equal(got, want)
    for a, b in ((np.inf, np.nan), (np.nan, 1.0), (-0.0, 0.0), (1.7e308, 1.7e308)):
        with np.errstate(over="ignore"):
            assert np.array_equal(_hypot(a, b), np.hypot(a, b), equal_nan=True)
