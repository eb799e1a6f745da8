"""sim_bridge.sim_clock.SimClock: simulated time for /clock (use_sim_time)."""
import numpy as np
import pytest

from sim_bridge.sim_clock import SimClock


def test_sim_clock_advances_by_idle_time_and_step_durations():
    c = SimClock(10**9, tool_speed_m_s=0.25, real_time_factor=2.0)
    assert c.now_ns == 10**9
    assert c.tick_wall(0.02) == 10**9 + 40_000_000  # 0.02 wall s at factor 2
    d = c.path_duration_s(np.array([[0, 0, 0], [0.3, 0, 0], [0.3, 0.4, 0]]))
    assert d == pytest.approx(0.7 / 0.25)
    assert c.advance_s(d) == 10**9 + 40_000_000 + 2_800_000_000
    assert c.path_duration_s(np.zeros((1, 3))) == 0.0
    t = c.now_ns
    assert c.advance_s(-1.0) == t  # never backwards


@pytest.mark.parametrize('kwargs', [{'tool_speed_m_s': 0.0}, {'real_time_factor': -1.0}])
def test_sim_clock_rejects_bad_settings(kwargs):
    with pytest.raises(ValueError):
        SimClock(0, **kwargs)
