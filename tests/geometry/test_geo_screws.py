"""Screws, twists and wrenches (RBOT101 §5.1) against modern_robotics and by hand."""
from __future__ import annotations

import modern_robotics as mr
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rbot_geometry import screws, se3
from rbot_geometry.errors import GeometryError

vec3 = arrays(np.float64, 3, elements=st.floats(-5, 5))
dirs = vec3.filter(lambda v: np.linalg.norm(v) > 1e-2)
pitches = st.floats(-3, 3)


@given(vec3, dirs, pitches)
def test_twist_from_axis_matches_modern_robotics(q, w, h):
    s = screws.twist_from_axis(q, w, h)
    np.testing.assert_allclose(s, mr.ScrewToAxis(q, w / np.linalg.norm(w), h), atol=1e-12)


@given(vec3, dirs, pitches, st.floats(0.1, 4))
def test_pitch_magnitude_axis_recovered(q, w, h, rate):
    s = screws.twist_from_axis(q, w, h, theta_dot=rate)
    ax = screws.screw_axis(s)
    u = w / np.linalg.norm(w)
    assert abs(ax.pitch - h) < 1e-9 and abs(ax.magnitude - rate) < 1e-12
    np.testing.assert_allclose(ax.direction, u, atol=1e-12)
    # the recovered point lies on the axis through q: (point - q) ∥ u
    np.testing.assert_allclose(np.cross(ax.point - q, u), 0, atol=1e-9)
    # Plücker: (L, M, N) = ω, (P, Q, R) = v - h ω = moment of the line = q × ω (RBOT101 eq. 5.1.5, corrected 5.1.1b)
    np.testing.assert_allclose(ax.plucker[3:], np.cross(q, rate * u), atol=1e-9)
    assert abs(ax.plucker[:3] @ ax.plucker[3:]) < 1e-9  # Plücker (Klein quadric) condition
    # the screw motion exp(ξ θ) rotates about the axis by θ and slides h θ along it
    th = 0.7
    T = se3.exp(s / rate * th)
    np.testing.assert_allclose(se3.act(T, q), q + h * th * u, atol=1e-9)


def test_infinite_pitch():
    s = screws.twist_from_axis([1.0, 2.0, 3.0], [0, 0, 2.0], np.inf, theta_dot=0.5)
    np.testing.assert_allclose(s, [0, 0, 0, 0, 0, 0.5])
    assert screws.pitch(s) == np.inf and screws.magnitude(s) == 0.5
    ax = screws.screw_axis(s)
    np.testing.assert_allclose(ax.direction, [0, 0, 1])
    np.testing.assert_allclose(ax.plucker, [0, 0, 0.5, 0, 0, 0])
    with pytest.raises(GeometryError, match="zero twist"):
        screws.screw_axis(np.zeros(6))


def test_wrench_pitch_and_reciprocity():
    f = np.array([0.0, 0.0, 2.0])
    m = np.array([0.0, 0.0, 0.6])  # a wrench [m; f] along z through the origin with pitch 0.3
    assert abs(screws.wrench_pitch(np.concatenate([m, f])) - 0.3) < 1e-15
    assert screws.wrench_pitch(np.concatenate([m, np.zeros(3)])) == np.inf
    # A pure force along z through the origin does no work on a rotation about z through the origin,
    # nor on a translation along x; it does work on a translation along z.
    F = np.concatenate([np.zeros(3), f])
    assert screws.reciprocal_product(screws.twist_from_axis([0, 0, 0], [0, 0, 1], 0.0), F) == 0.0
    assert screws.reciprocal_product(screws.twist_from_axis([0, 0, 0], [1, 0, 0], np.inf), F) == 0.0
    assert screws.reciprocal_product(screws.twist_from_axis([0, 0, 0], [0, 0, 1], np.inf), F) == 2.0


@given(arrays(np.float64, 6, elements=st.floats(-3, 3)), arrays(np.float64, 6, elements=st.floats(-3, 3)),
       arrays(np.float64, 6, elements=st.floats(-1, 1)))
def test_reciprocal_product_is_frame_invariant(xi, F, g):
    """Power is invariant: (Ad_T ξ)ᵀ (Ad_T⁻ᵀ F) = ξᵀ F (a wrench [m; f] transforms by Ad_{T⁻¹}ᵀ)."""
    T = se3.exp(g)
    xi2 = se3.adjoint(T) @ xi
    F2 = se3.adjoint(se3.inverse(T)).T @ F
    assert abs(screws.reciprocal_product(xi2, F2) - screws.reciprocal_product(xi, F)) < 1e-8
