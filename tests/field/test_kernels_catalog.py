"""The B-spline and sixth-order kernels against their published forms (issue 11's catalogue).

References computed here independently: the uniform cubic B-spline by its textbook formula
``B_3(x) = ((2 - |x|)^3_+ - 4 (1 - |x|)^3_+) / 6`` (support 2, integral 1, ``B_3(0) = 2/3``),
the sixth-order polynomial expanded by hand, closed-form integrals, and the inverse near the
flat top from the kernels' Taylor expansions.
"""

import math

import numpy as np
import pytest

from implicit_addon.field.kernels import KERNELS, BlenderKernel, BSplineKernel, Kernel, SixthOrderKernel


def b3(x):
    x = np.abs(x)
    return (np.maximum(2 - x, 0) ** 3 - 4 * np.maximum(1 - x, 0) ** 3) / 6


def test_bspline_is_the_scaled_cubic_b_spline():
    k = BSplineKernel()
    s = np.linspace(0, 1.3, 1001)
    np.testing.assert_allclose(k.value(s), 1.5 * b3(2 * s), rtol=0, atol=1e-15)
    h = 1e-6
    x = 2 * s[1:-1]
    fd = 1.5 * (b3(x + 2 * h) - b3(x - 2 * h)) / (2 * h)
    np.testing.assert_allclose(k.derivative(s[1:-1]), fd, atol=1e-8)
    # The survey's numbers: h(0) = 2/3 and h(0.72235) ~ h(0)/2 for the B-spline of support 2.
    assert b3(0.0) == pytest.approx(2 / 3)
    assert k.value(np.array([0.72235 / 2]))[0] == pytest.approx(0.5, abs=2e-5)
    assert k.inverse(0.5) == pytest.approx(0.72235 / 2, abs=1e-5)
    # Integral 1 of B_3 -> int_0^1 k(s) ds = 3/2 * 1/2 * 1/2 = 3/8 (Simpson on each cubic piece).
    x = np.linspace(0, 1, 2001)
    v = k.value(x)
    simpson = (x[1] - x[0]) / 3 * (v[0] + v[-1] + 4 * v[1:-1:2].sum() + 2 * v[2:-1:2].sum())
    assert simpson == pytest.approx(3 / 8, abs=1e-14)


def test_bspline_is_c2_at_its_knots():
    k = BSplineKernel()
    for knot in (0.5, 1.0):
        a, b = knot - 1e-7, min(knot + 1e-7, 1.0)
        assert abs(k.value(np.array([a]))[0] - k.value(np.array([b]))[0]) < 1e-6
        assert abs(k.derivative(np.array([a]))[0] - k.derivative(np.array([b]))[0]) < 1e-5
    # second derivative -12 + 36 s (inner) and 12 (1 - s) (outer): both 6 at s = 1/2
    h = 1e-4
    xs = (0.5 - 2 * h, 0.5 + 2 * h)
    d2 = [float((k.value(np.array([x + h])) - 2 * k.value(np.array([x])) + k.value(np.array([x - h])))[0])
          / h**2 for x in xs]
    assert d2 == pytest.approx([-12 + 36 * xs[0], 12 * (1 - xs[1])], abs=1e-5)
    assert -12 + 36 * 0.5 == 12 * (1 - 0.5) == 6


def test_sixth_order_expanded_form_and_integral():
    k = SixthOrderKernel()
    s = np.linspace(0, 1.2, 241)
    expanded = np.where(s < 1, 1 - 6 * s**4 + 8 * s**6 - 3 * s**8, 0.0)
    np.testing.assert_allclose(k.value(s), expanded, atol=2e-15)
    np.testing.assert_allclose(k.derivative(s), np.where(s < 1, -24 * s**3 + 48 * s**5 - 24 * s**7, 0.0),
                               atol=1e-14)
    # int_0^1 (1 - 6 s^4 + 8 s^6 - 3 s^8) ds = 1 - 6/5 + 8/7 - 1/3 = 64/105
    x, w = np.polynomial.legendre.leggauss(8)
    assert float(np.sum(w * k.value(0.5 + 0.5 * x)) * 0.5) == pytest.approx(64 / 105, rel=1e-14)
    # Distinct from Wyvill's modified kernel (1 - s^2)^3 (the `blender` kernel): flat top.
    assert k.value(np.array([0.3]))[0] == pytest.approx(1 - 6 * 0.3**4 + 8 * 0.3**6 - 3 * 0.3**8)
    assert k.value(np.array([0.3]))[0] - BlenderKernel().value(np.array([0.3]))[0] > 0.2


@pytest.mark.parametrize("k", [BSplineKernel(), SixthOrderKernel()], ids=lambda k: k.name)
def test_closed_form_inverse_matches_bisection(k):
    y = np.concatenate([np.logspace(-14, -1, 60), np.linspace(0.01, 0.99, 500)])
    s = k.inverse(y)
    ref = Kernel._inverse(k, y)  # the base class's 64-step bisection
    np.testing.assert_allclose(s, ref, rtol=1e-12, atol=0)
    np.testing.assert_allclose(k.value(s), y, rtol=1e-13, atol=1e-17)


def test_inverse_near_the_flat_top_follows_the_taylor_expansion():
    y = 1 - np.logspace(-15, -5, 30)
    e = 1 - y  # exact in double (Sterbenz): the y the kernels see
    # B-spline: 1 - k = 6 s^2 - 6 s^3 -> s = sqrt(e / 6) (1 + sqrt(e / 6) / 2 + ...)
    s = BSplineKernel().inverse(y)
    r = np.sqrt(e / 6)
    np.testing.assert_allclose(s, r * (1 + r / 2 + 5 * r * r / 8), rtol=1e-6)
    # Sixth order: 1 - k = 6 s^4 - 8 s^6 + ... -> s = (e / 6)^(1/4) (1 + (e / 6)^(1/2) / 3 + ...)
    s = SixthOrderKernel().inverse(y)
    r = (e / 6) ** 0.25
    np.testing.assert_allclose(s, r * (1 + r * r / 3), rtol=1e-5)


def test_new_kernels_are_registered_by_name():
    assert isinstance(KERNELS["bspline"](), BSplineKernel)
    assert isinstance(KERNELS["sixth_order"](), SixthOrderKernel)
    assert BSplineKernel.support == SixthOrderKernel.support == 1.0
    assert math.isclose(BSplineKernel().peak, 1.0) and math.isclose(SixthOrderKernel().peak, 1.0)
