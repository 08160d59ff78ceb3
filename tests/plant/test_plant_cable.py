"""The capture cable and reel: slack gives nothing, taut gives k·stretch, the reel law."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.plant.cable import CableReel

K = 1.0e4  # N/m
V = 0.004  # m/s


def reel(damping: float = 0.0, min_length: float = 0.0) -> CableReel:
    cable = CableReel(K, damping, V, min_length)
    cable.attach(1_000_000, 0.3)
    return cable


def test_unattached_cable_has_no_force() -> None:
    cable = CableReel(K, 0.0, V, 0.0)
    assert cable.tension(10.0, 0.0, 0) == 0.0
    assert cable.free_length(0) == (0.0, 0.0)


@given(st.floats(0.0, 0.3), st.floats(0.0, 1.0e6).map(int))
def test_slack_cable_gives_zero(length: float, dt_us: int) -> None:
    cable = reel()
    free, _ = cable.free_length(1_000_000 + dt_us)
    assert cable.tension(min(length, free), 0.0, 1_000_000 + dt_us) == 0.0


@given(st.floats(1e-6, 0.5))
def test_taut_cable_is_k_times_stretch(stretch: float) -> None:
    cable = reel()
    t_us = 1_000_000  # reel starts now: free length still 0.3
    assert cable.tension(0.3 + stretch, 0.0, t_us) == pytest.approx(K * stretch, rel=1e-12)


def test_reel_pulls_in_at_speed_then_stops_at_the_end_stop() -> None:
    cable = reel(min_length=0.1)
    assert cable.free_length(500_000) == (0.3, 0.0)  # before attach time: held
    length, rate = cable.free_length(1_000_000 + 10_000_000)  # 10 s later
    assert length == pytest.approx(0.3 - V * 10.0, abs=1e-15)
    assert rate == -V
    assert cable.free_length(1_000_000 + 60_000_000) == (0.1, 0.0)  # end stop reached at 50 s


def test_stop_holds_the_free_length_and_release_slackens() -> None:
    cable = reel()
    cable.stop(6_000_000)
    held = 0.3 - V * 5.0
    assert cable.free_length(9_000_000) == (pytest.approx(held, abs=1e-15), 0.0)
    assert cable.tension(held + 0.01, 0.0, 9_000_000) == pytest.approx(K * 0.01)
    cable.release()
    assert cable.tension(held + 0.01, 0.0, 9_000_000) == 0.0


def test_damping_acts_only_while_taut_and_never_pushes() -> None:
    cable = reel(damping=2000.0)
    assert cable.tension(0.3 + 0.001, 0.1, 1_000_000) == pytest.approx(K * 0.001 + 200.0)
    assert cable.tension(0.3 + 0.001, -1.0, 1_000_000) == 0.0  # k·x + c·ẋ < 0 → 0
    assert cable.tension(0.29, 1.0, 1_000_000) == 0.0  # slack: no damper either


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError):
        CableReel(0.0, 0.0, V, 0.0)
    with pytest.raises(ValueError):
        reel().attach(0, -0.1)
