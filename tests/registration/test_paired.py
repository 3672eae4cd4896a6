"""Paired registration (Kabsch, Horn) against scipy, an Umeyama written from the paper, and generated truth."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from rbot_registration.errors import (
    DegenerateConfigurationError,
    InvalidWeightsError,
    MismatchedPointsError,
    NonFiniteError,
    RegistrationError,
    TooFewPointsError,
)
from rbot_registration.paired import expected_tre, horn, kabsch, register_paired
from rbot_registration.paired_batched import horn_batched, kabsch_batched

METHODS = [kabsch, horn]


def _umeyama(src: np.ndarray, dst: np.ndarray):
    """Umeyama 1991, Least-squares estimation of transformation parameters..., eqs. 38-42, as written there."""
    n = src.shape[0]
    mu_x, mu_y = src.mean(0), dst.mean(0)
    sigma_x2 = ((src - mu_x) ** 2).sum() / n
    cov = (dst - mu_y).T @ (src - mu_x) / n  # Sigma_xy
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(cov) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    c = np.trace(np.diag(D) @ S) / sigma_x2
    t = mu_y - c * R @ mu_x
    return R, t, c


def _problem(rng, n=12, noise=0.0, scale=1.0):
    measured = rng.normal(size=(n, 3))
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(size=3) * 2
    model = scale * measured @ R.T + t + rng.normal(scale=noise, size=(n, 3)) if noise else scale * measured @ R.T + t
    return model, measured, R, t


def _angle(Ra, Rb):
    return np.linalg.norm(Rotation.from_matrix(Ra @ Rb.T).as_rotvec())


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("weighted", [False, True])
def test_kabsch_horn_agree_with_scipy_align_vectors(seed, weighted):
    rng = np.random.default_rng(seed)
    model, measured, _, _ = _problem(rng, n=9, noise=0.05)
    w = rng.uniform(0.05, 2.0, size=9) if weighted else None
    wn = np.ones(9) / 9 if w is None else w / w.sum()
    # scipy on the data centred about the (weighted) centroids: align_vectors(a, b) finds R with a ~= R b.
    ref, _ = Rotation.align_vectors(model - wn @ model, measured - wn @ measured, weights=w)
    rk, rh = kabsch(model, measured, w), horn(model, measured, w)
    np.testing.assert_allclose(rk.R, ref.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(rh.R, ref.as_matrix(), atol=1e-10)
    np.testing.assert_allclose(rk.t, rh.t, atol=1e-10)
    np.testing.assert_allclose(rk.t, wn @ model - ref.as_matrix() @ (wn @ measured), atol=1e-10)
    assert rk.fre == pytest.approx(rh.fre, rel=1e-10)
    assert rk.condition == pytest.approx(rh.condition, rel=1e-8)


def test_weights_equal_to_duplicating_points():
    rng = np.random.default_rng(7)
    model, measured, _, _ = _problem(rng, n=6, noise=0.1)
    w = np.array([1, 2, 3, 1, 1, 2], dtype=float)
    rep = np.repeat(np.arange(6), w.astype(int))
    for fn in METHODS:
        a, b = fn(model, measured, w), fn(model[rep], measured[rep])
        np.testing.assert_allclose(a.T_model_measured, b.T_model_measured, atol=1e-12)
        assert a.fre == pytest.approx(b.fre, rel=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_similarity_agrees_with_umeyama_and_truth(seed):
    rng = np.random.default_rng(100 + seed)
    model, measured, R, t = _problem(rng, n=10, noise=0.01, scale=rng.uniform(0.2, 5.0))
    Ru, tu, cu = _umeyama(measured, model)
    for fn in METHODS:
        res = fn(model, measured, with_scale=True)
        np.testing.assert_allclose(res.R, Ru, atol=1e-10)
        np.testing.assert_allclose(res.t, tu, atol=1e-10)
        assert res.s == pytest.approx(cu, rel=1e-10)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cu * Ru, tu
        np.testing.assert_allclose(res.T_model_measured, T, atol=1e-10)
        # T maps homogeneous measured points onto the registered ones.
        h = np.c_[measured, np.ones(10)] @ res.T.T
        np.testing.assert_allclose(h[:, :3], res.apply(measured), atol=1e-12)
    exact = kabsch(*_problem(rng, n=5, scale=3.0)[:2], with_scale=True)
    assert exact.s == pytest.approx(3.0, rel=1e-12) and exact.fre < 1e-12


@settings(max_examples=60, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1),
       t=st.lists(st.floats(-10, 10), min_size=3, max_size=3),
       log_s=st.floats(-1.5, 1.5),
       noise=st.sampled_from([0.0, 1e-6, 1e-3]),
       seed=st.integers(0, 2 ** 31 - 1),
       with_scale=st.booleans())
def test_random_transforms_recovered_within_noise(q, t, log_s, noise, seed, with_scale):
    rng = np.random.default_rng(seed)
    n = 8
    R = Rotation.from_quat(np.asarray(q), scalar_first=True).as_matrix()
    s = float(np.exp(log_s)) if with_scale else 1.0
    measured = rng.uniform(-1, 1, size=(n, 3))
    model = s * measured @ R.T + np.asarray(t) + rng.normal(scale=noise, size=(n, 3))
    for fn in METHODS:
        res = fn(model, measured, with_scale=with_scale)
        assert np.linalg.det(res.R) == pytest.approx(1.0, abs=1e-12)
        # rotation error of the order of noise / spread (spread ~ 0.6 here); 50x margin, plus rounding
        tol = 50 * noise / s + 1e-9
        assert _angle(res.R, R) <= tol
        assert res.s == pytest.approx(s, rel=50 * noise / s + 1e-9)
        assert np.linalg.norm(res.t - t) <= 50 * noise * (1 + np.linalg.norm(t)) + 1e-8 * (1 + np.linalg.norm(t))
        assert res.fre <= 5 * noise + 1e-9 * (1 + np.linalg.norm(t))


@pytest.mark.parametrize("fn", METHODS)
def test_reflected_and_planar_inputs_give_proper_rotations(fn):
    rng = np.random.default_rng(3)
    measured = rng.normal(size=(10, 3))
    mirrored = measured * np.array([1.0, 1.0, -1.0])  # the exact fit is a reflection
    res = fn(mirrored, measured)
    assert np.linalg.det(res.R) == pytest.approx(1.0, abs=1e-12)
    ref, _ = Rotation.align_vectors(mirrored - mirrored.mean(0), measured - measured.mean(0))
    np.testing.assert_allclose(res.R, ref.as_matrix(), atol=1e-9)
    assert res.fre > 0.1  # a rotation cannot fit a mirror image
    planar = np.c_[rng.normal(size=(7, 2)), np.zeros(7)]
    R = Rotation.random(random_state=4).as_matrix()
    for target in (planar @ R.T, (planar * [1, -1, 1]) @ R.T):
        res = fn(target, planar)
        assert np.linalg.det(res.R) == pytest.approx(1.0, abs=1e-12)
    res = fn(planar @ R.T, planar)
    np.testing.assert_allclose(res.R, R, atol=1e-10)


def test_result_quaternion_matches_its_rotation():
    res = horn(*_problem(np.random.default_rng(5))[:2])
    np.testing.assert_allclose(Rotation.from_quat(res.quaternion_wxyz, scalar_first=True).as_matrix(), res.R,
                               atol=1e-14)
    k = kabsch(*_problem(np.random.default_rng(5))[:2])
    np.testing.assert_allclose(k.quaternion_wxyz, Rotation.from_matrix(k.R).as_quat(scalar_first=True, canonical=True),
                               atol=1e-12)


# ------------------------------------------------------------------------------------------------ input checks
@pytest.mark.parametrize("fn", [kabsch, horn, register_paired])
def test_input_errors_raise_specific_classes(fn):
    rng = np.random.default_rng(0)
    m, q, _, _ = _problem(rng, n=5)
    with pytest.raises(TooFewPointsError):
        fn(m[:2], q[:2])
    with pytest.raises(MismatchedPointsError, match=r"\(5, 3\) vs \(4, 3\)"):
        fn(m, q[:4])
    with pytest.raises(MismatchedPointsError):
        fn(m[:, :2], q[:, :2])
    bad = q.copy()
    bad[2, 1] = np.nan
    with pytest.raises(NonFiniteError, match=r"\[2\]"):
        fn(m, bad)
    bad[2, 1] = np.inf
    with pytest.raises(NonFiniteError):
        fn(bad, q)
    with pytest.raises(InvalidWeightsError, match="-1"):
        fn(m, q, weights=[1, 1, -1, 1, 1])
    with pytest.raises(InvalidWeightsError, match="all zero"):
        fn(m, q, weights=np.zeros(5))
    with pytest.raises(InvalidWeightsError):
        fn(m, q, weights=np.ones(4))
    with pytest.raises(InvalidWeightsError):
        fn(m, q, weights=[1, 1, np.nan, 1, 1])
    with pytest.raises(TooFewPointsError):
        fn(m, q, weights=[1, 1, 0, 0, 0])
    for cls in (TooFewPointsError, MismatchedPointsError, NonFiniteError, InvalidWeightsError,
                DegenerateConfigurationError):
        assert issubclass(cls, RegistrationError) and issubclass(cls, ValueError)


@pytest.mark.parametrize("fn", METHODS)
def test_collinear_and_coincident_detection(fn):
    rng = np.random.default_rng(1)
    line = np.outer(rng.normal(size=6), [0.3, -0.5, 0.8]) + [1.0, 2.0, 3.0]
    good = rng.normal(size=(6, 3))
    with pytest.raises(DegenerateConfigurationError) as e:
        fn(good, line)
    assert e.value.kind == "collinear" and "measured" in str(e.value)
    with pytest.raises(DegenerateConfigurationError) as e:
        fn(line, good)
    assert e.value.kind == "collinear" and "model" in str(e.value)
    with pytest.raises(DegenerateConfigurationError) as e:
        fn(good, np.tile([1e3, -2e3, 5.0], (6, 1)))
    assert e.value.kind == "coincident"
    # nearly collinear at 1e-9 relative: still collinear; at 1e-3 it registers but reports a large condition
    off = line + np.outer(rng.normal(size=6), [1, 0, 0]) * 1e-9
    with pytest.raises(DegenerateConfigurationError):
        fn(good, off)
    thin = line + rng.normal(size=(6, 3)) * 1e-3
    assert fn(thin @ Rotation.random(random_state=2).as_matrix().T, thin).condition > 1e2
    # weights decide: zero weight on the only off-line point makes the weighted set collinear
    pts = np.vstack([line[:4], [[5.0, -1.0, 0.0]]])
    with pytest.raises(DegenerateConfigurationError):
        fn(pts, pts, weights=[1, 1, 1, 1, 0])
    assert fn(pts, pts, weights=[1, 1, 1, 1, 1]).fre < 1e-12


def test_condition_is_one_for_isotropic_fiducials():
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    assert kabsch(cube, cube).condition == pytest.approx(1.0)
    flat = cube * [1.0, 1.0, 0.01]
    assert kabsch(flat, flat).condition == pytest.approx(2.0 / 1.0001, rel=1e-6)  # (1+1)/(1+1e-4)


def test_inputs_not_mutated_and_result_frozen():
    rng = np.random.default_rng(2)
    m, q, _, _ = _problem(rng, n=6, noise=0.1)
    w = rng.uniform(size=6)
    copies = [a.copy() for a in (m, q, w)]
    res = horn(m, q, w, with_scale=True, targets=m[:2], fle=0.1)
    for a, b in zip((m, q, w), copies):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.s = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        res.R[0, 0] = 0.0


# ------------------------------------------------------------------------------------------------ FRE / TRE
def test_expected_tre_and_fre_match_monte_carlo():
    """FWM 1998 against simulation: isotropic FLE on the measured fiducials, many trials, RMS errors."""
    rng = np.random.default_rng(11)
    fiducials = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.08, 0], [0, 0, 0.06], [0.09, 0.07, 0.02], [0.03, 0.1, 0.05],
                          [0.07, 0.01, 0.08]])  # metres, an irregular 10 cm configuration
    targets = np.array([[0.05, 0.05, 0.03], [0.3, 0.0, 0.0], [0.0, -0.2, 0.25], [-0.4, 0.4, -0.4]])
    fle = 0.5e-3  # RMS 3-D localisation error
    R0 = Rotation.random(random_state=3).as_matrix()
    t0 = np.array([0.2, -0.1, 0.5])
    measured_true = (fiducials - t0) @ R0  # model = R0 measured + t0
    targets_measured = (targets - t0) @ R0
    trials = 4000
    noise = rng.normal(scale=fle / np.sqrt(3), size=(trials,) + fiducials.shape)
    batch = kabsch_batched(np.broadcast_to(fiducials, noise.shape), measured_true + noise)
    mapped = np.einsum("bij,mj->bmi", batch.R, targets_measured) + batch.t[:, None, :]
    tre_mc = np.sqrt(((mapped - targets) ** 2).sum(-1).mean(0))
    res = kabsch(fiducials, measured_true + noise[0], targets=targets, fle=fle)
    np.testing.assert_allclose(res.tre_expected, tre_mc, rtol=0.10)
    np.testing.assert_allclose(expected_tre(fiducials, targets, fle), res.tre_expected)
    fre_mc = np.sqrt((batch.fre ** 2).mean())
    assert res.fre_expected == pytest.approx(fre_mc, rel=0.10)
    # the point of the figure: a target far from the fiducials has a much larger error than the FRE suggests
    assert res.tre_expected[-1] > 3 * res.fre_expected


def test_targets_need_fle():
    m, q, _, _ = _problem(np.random.default_rng(0))
    with pytest.raises(RegistrationError, match="fle"):
        register_paired(m, q, targets=m[:2])
    with pytest.raises(RegistrationError):
        register_paired(m, q, targets=m[:2], fle=-1.0)
    with pytest.raises(RegistrationError):
        register_paired(m, q, method="svd")


def test_to_dict_is_json_ready():
    import json

    m, q, _, _ = _problem(np.random.default_rng(0), noise=0.01)
    d = register_paired(m, q, method="horn", targets=m[:3], fle=0.01).to_dict()
    back = json.loads(json.dumps(d))
    assert np.asarray(back["T_model_measured"]).shape == (4, 4)
    assert len(back["tre_expected"]) == 3 and back["method"] == "horn" and back["n_points"] == 12


# ------------------------------------------------------------------------------------------------ batched
@pytest.mark.parametrize("batched, single", [(kabsch_batched, kabsch), (horn_batched, horn)])
@pytest.mark.parametrize("with_scale", [False, True])
def test_batched_matches_single(batched, single, with_scale):
    rng = np.random.default_rng(4)
    B, n = 40, 6
    measured = rng.normal(size=(B, n, 3))
    R = Rotation.random(B, random_state=5).as_matrix()
    s = rng.uniform(0.5, 2.0, size=B)
    model = s[:, None, None] * measured @ np.swapaxes(R, 1, 2) + rng.normal(size=(B, 1, 3)) \
        + rng.normal(scale=0.05, size=(B, n, 3))
    model[0] = measured[0] * [1, 1, -1]  # a reflection problem in the batch
    w = rng.uniform(0.1, 1.0, size=(B, n))
    for weights in (None, w, w[0]):
        res = batched(model, measured, weights, with_scale=with_scale)
        assert np.allclose(np.linalg.det(res.R), 1.0)
        for b in (0, 1, 17, B - 1):
            wb = None if weights is None else (weights[b] if weights.ndim == 2 else weights)
            one = single(model[b], measured[b], wb, with_scale=with_scale)
            np.testing.assert_allclose(res.R[b], one.R, atol=1e-10)
            np.testing.assert_allclose(res.T[b], one.T, atol=1e-10)
            assert res.fre[b] == pytest.approx(one.fre, rel=1e-9)
            assert res.condition[b] == pytest.approx(one.condition, rel=1e-7)


@pytest.mark.parametrize("batched", [kabsch_batched, horn_batched])
def test_batched_errors_and_degenerate_marking(batched):
    rng = np.random.default_rng(6)
    q = rng.normal(size=(5, 4, 3))
    m = q + 1.0
    with pytest.raises(MismatchedPointsError):
        batched(m, q[:, :3])
    with pytest.raises(TooFewPointsError):
        batched(m[:, :2], q[:, :2])
    bad = q.copy()
    bad[3, 0, 0] = np.nan
    with pytest.raises(NonFiniteError, match=r"\[3\]"):
        batched(m, bad)
    with pytest.raises(InvalidWeightsError):
        batched(m, q, weights=-np.ones(4))
    with pytest.raises(InvalidWeightsError):
        batched(m, q, weights=np.zeros((5, 4)))
    q[2] = np.outer(rng.normal(size=4), [1, 2, 3])  # collinear problem 2
    m[2] = q[2]
    with pytest.raises(DegenerateConfigurationError, match=r"\[2\]"):
        batched(m, q)
    res = batched(m, q, on_degenerate="nan")
    assert res.degenerate.tolist() == [False, False, True, False, False]
    assert np.isnan(res.R[2]).all() and np.isfinite(res.R[[0, 1, 3, 4]]).all()
