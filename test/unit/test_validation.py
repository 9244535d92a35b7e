"""The shared configuration checks: what they refuse, and that the message names the value."""

import math

import numpy as np
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import finite_vector, nonnegative, positive


@pytest.mark.parametrize('value', [0.0, -1.0, math.nan, math.inf, -math.inf])
def test_positive_refuses_zero_negative_and_non_finite(value: float) -> None:
    with pytest.raises(ConfigError, match=r'gamma must be a finite number > 0'):
        positive('gamma', value)


def test_nonnegative_accepts_zero_and_refuses_below() -> None:
    assert nonnegative('margin', 0) == 0.0 and positive('gamma', '2.5') == 2.5
    with pytest.raises(ConfigError, match=r'margin must be a finite number >= 0, got -0.1'):
        nonnegative('margin', -0.1)


@pytest.mark.parametrize('value', [[1.0, 2.0], [1.0, 2.0, math.nan], [[1.0, 2.0, 3.0]]])
def test_finite_vector_refuses_wrong_size_and_nan(value) -> None:
    with pytest.raises(ConfigError, match=r'line_start must be 3 finite numbers \(x, y, z in m\)'):
        finite_vector('line_start', value, 3, 'x, y, z in m')


def test_finite_vector_returns_floats() -> None:
    out = finite_vector('q0', (0, 1, 2), 3)
    assert out.dtype == float and np.array_equal(out, [0.0, 1.0, 2.0])


def test_a_refusal_shows_values_as_a_user_typed_them() -> None:
    """An array in a refusal reads [0.8, 0.3], never array([0.8, 0.3])."""
    import numpy as np
    import pytest
    from cbf_safety.core.errors import ConfigError
    from cbf_safety.core.validation import finite_vector
    with pytest.raises(ConfigError) as refused:
        finite_vector('line_start', np.array([0.8, 0.3]), 3, 'x, y, z in m')
    assert str(refused.value) == ('line_start must be 3 finite numbers (x, y, z in m), '
                                  'got [0.8, 0.3]')
