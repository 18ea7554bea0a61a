"""Collocation matrix M of report eq. 15 against the values printed in eq. 31."""
import numpy as np
from numpy.testing import assert_allclose
import pytest

from tank_mpc.collocation import (collocation_matrix, exact_radau_points_3,
                                  radau_collocation_matrix, radau_points, REPORT_M_EQ31,
                                  REPORT_RADAU_POINTS)

# Eq. 31 prints four decimals: agreement to half a unit in the last place.
PRINTED_ATOL = 0.5e-4


@pytest.mark.parametrize('source', ['report points', 'casadi points'])
def test_m_matches_report_eq31(source):
    points = REPORT_RADAU_POINTS if source == 'report points' else radau_points(3)
    m = collocation_matrix(points)
    assert_allclose(m, np.array(REPORT_M_EQ31), rtol=0, atol=PRINTED_ATOL,
                    err_msg=f'M from the {source} differs from report eq. 31')


def test_casadi_radau_points_are_the_reports_and_the_closed_form():
    assert_allclose(radau_points(3), REPORT_RADAU_POINTS, rtol=0, atol=0.5e-6,
                    err_msg='report section 3.5 prints the points to six decimals')
    assert_allclose(radau_points(3), exact_radau_points_3(), rtol=0, atol=1e-12,
                    err_msg='(4 -+ sqrt 6)/10 and 1')


@pytest.mark.parametrize('degree', [1, 2, 3, 4, 5])
def test_m_integrates_polynomials_of_the_collocation_degree_exactly(degree):
    # x(t) = t^j for j = 1..K: x(t_k) - x(0) = sum_m M_km * j t_m^(j-1).
    t = radau_points(degree)
    m = radau_collocation_matrix(degree)
    for j in range(1, degree + 1):
        assert_allclose(m @ (j * t ** (j - 1)), t ** j, rtol=0, atol=1e-12,
                        err_msg=f'degree {degree}: t^{j} not integrated exactly')


def test_last_row_is_radau_quadrature_and_rows_sum_to_the_points():
    m = radau_collocation_matrix(3)
    assert_allclose(m.sum(axis=1), radau_points(3), rtol=0, atol=1e-14,
                    err_msg='a constant derivative integrates to t_k')
    # Radau IIA weights for 3 stages: (16 - sqrt 6)/36, (16 + sqrt 6)/36, 1/9.
    s6 = np.sqrt(6.0)
    assert_allclose(m[-1], [(16 - s6) / 36, (16 + s6) / 36, 1 / 9], rtol=0, atol=1e-14,
                    err_msg='last row of M is not the Radau IIA quadrature')


@pytest.mark.parametrize('points, message', [
    ([], 'at least one'),
    ([0.0, 1.0], 'positive'),
    ([0.5, 0.5], 'distinct'),
    ([float('nan')], 'finite'),
])
def test_bad_points_are_rejected(points, message):
    with pytest.raises(ValueError, match=message):
        collocation_matrix(points)
