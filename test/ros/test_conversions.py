"""Message conversions that carry meaning beyond their fields: the data behind a prediction."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.ros.conversions import obstacle_state_msg, obstacle_states


@pytest.mark.parametrize('measured', [None, 1797900000.123456789 - 0.1, 1797900000.3])
def test_a_prediction_keeps_the_stamp_of_the_estimate_it_was_made_from(measured):
    """``/predicted/obstacle_state`` is stamped now + τ; the estimate's stamp (older, or
    newer from a host whose clock runs ahead) comes back from ``time_from_start`` to the ns,
    and an estimate (no ``measured_s``) reads back as one."""
    rng = np.random.default_rng(3)
    sent = ObstacleStates(1797900000.123456789, ['box', 'hand#unconfirmed'],
                          *rng.normal(size=(3, 2, 3)), measured)
    got = obstacle_states(obstacle_state_msg(sent))
    assert got.names == sent.names
    np.testing.assert_array_equal(got.positions, sent.positions)
    assert got.stamp_s == pytest.approx(sent.stamp_s, abs=1e-9)
    if measured is None:
        assert got.measured_s is None and got.source_stamp_s == got.stamp_s
    else:
        assert got.measured_s == pytest.approx(measured, abs=2e-9)
