"""BenchClock: exact order, exact times, drift-free periods, cancel/reschedule semantics."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.canopen.clock import BenchClock, Timer

# -- properties -------------------------------------------------------------------------------


@given(
    times=st.lists(st.integers(0, 10_000), max_size=40),
    steps=st.lists(st.integers(0, 3_000), min_size=1, max_size=10),
)
def test_one_shots_fire_in_due_then_creation_order_at_their_due_time(
    times: list[int], steps: list[int]
) -> None:
    clock = BenchClock()
    fired: list[tuple[int, int]] = []
    for i, t in enumerate(times):
        clock.call_at(t, lambda i=i: fired.append((clock.now_us, i)))
    target = 0
    for step in steps:
        target += step
        clock.advance_to(target)
        assert clock.now_us == target
    expected = sorted((t, i) for i, t in enumerate(times) if t <= target)
    assert fired == expected


@given(
    timers=st.lists(st.tuples(st.integers(1, 500), st.integers(0, 1_000)), min_size=1, max_size=6),
    steps=st.lists(st.integers(0, 2_000), min_size=1, max_size=8),
)
def test_periodic_timers_fire_at_first_plus_k_period_in_global_order(
    timers: list[tuple[int, int]], steps: list[int]
) -> None:
    clock = BenchClock()
    fired: list[tuple[int, int]] = []
    for i, (period, first) in enumerate(timers):
        clock.call_every(period, lambda i=i: fired.append((clock.now_us, i)), first_at_us=first)
    end = sum(steps)
    for step in steps:
        clock.advance_by(step)
    expected = sorted(
        (first + k * period, i)
        for i, (period, first) in enumerate(timers)
        for k in range(max(0, (end - first) // period + 1) if first <= end else 0)
    )
    assert fired == expected


@given(
    timers=st.lists(st.tuples(st.integers(1, 400), st.integers(0, 1_000)), min_size=1, max_size=6),
    stop_first=st.integers(0, 1_500),
    stop_period=st.integers(1, 700),
    rounds=st.integers(1, 4),
)
def test_advance_before_runs_exactly_what_comes_before_the_timer(
    timers: list[tuple[int, int]], stop_first: int, stop_period: int, rounds: int
) -> None:
    """advance_before(t) + advance_to(t's due) fires what advance_to alone would, in the
    same order; the first part ends right before t (every (due, creation) key below t's)."""

    def run(split: bool) -> list[tuple[int, int]]:
        clock = BenchClock()
        fired: list[tuple[int, int]] = []
        half = len(timers) // 2  # some created before the stop timer, some after
        others: list[Timer] = []

        def add(i: int, period: int, first: int) -> None:
            others.append(clock.call_every(period, lambda: fired.append((clock.now_us, i)),
                                           first_at_us=first))

        for i, (period, first) in enumerate(timers[:half]):
            add(i, period, first)
        stop = clock.call_every(stop_period, lambda: fired.append((clock.now_us, -1)),
                                first_at_us=stop_first)
        for i, (period, first) in enumerate(timers[half:], start=half):
            add(i, period, first)
        for _ in range(rounds):
            due = stop.due_us
            assert due is not None
            if split:
                before = len(fired)
                clock.advance_before(stop)
                assert clock.now_us == due and stop.due_us == due
                assert (due, -1) not in fired[before:]  # the stop timer itself did not fire
                key = (due, stop.seq)
                assert all((t.due_us, t.seq) > key for t in others)  # nothing left before it
            clock.advance_to(due)
        return fired

    assert run(split=True) == run(split=False)


def test_advance_before_a_timer_cancelled_on_the_way_stops_there() -> None:
    clock = BenchClock()
    fired: list[int] = []
    stop = clock.call_at(1_000, lambda: fired.append(1_000))
    clock.call_at(300, lambda: fired.append(300))
    clock.call_at(500, stop.cancel)
    clock.call_at(700, lambda: fired.append(700))
    assert clock.advance_before(stop) == 2
    assert fired == [300] and clock.now_us == 500  # where the cancelling callback ran
    clock.advance_to(1_000)
    assert fired == [300, 700]


@given(delays=st.lists(st.integers(0, 3), min_size=1, max_size=20))
def test_timers_armed_by_callbacks_for_now_run_in_the_same_advance(delays: list[int]) -> None:
    clock = BenchClock()
    fired: list[tuple[int, int]] = []

    def chain(i: int) -> None:
        fired.append((clock.now_us, i))
        if i + 1 < len(delays):
            clock.call_later(delays[i + 1], lambda: chain(i + 1))

    clock.call_at(delays[0], lambda: chain(0))
    clock.advance_to(sum(delays))
    expected_times = [sum(delays[: i + 1]) for i in range(len(delays))]
    assert fired == list(zip(expected_times, range(len(delays)), strict=True))


_OPS = st.one_of(
    st.tuples(st.just("once"), st.integers(0, 300)),
    st.tuples(st.just("every"), st.integers(1, 200), st.integers(0, 300)),
    st.tuples(st.just("cancel"), st.integers(0, 30)),
    st.tuples(st.just("reschedule"), st.integers(0, 30), st.integers(0, 300)),
    st.tuples(st.just("set_period"), st.integers(0, 30), st.integers(1, 200)),
    st.tuples(st.just("advance"), st.integers(0, 600)),
)


@given(ops=st.lists(_OPS, max_size=40))
def test_arm_cancel_reschedule_set_period_match_a_reference_model(ops: list[tuple]) -> None:
    """Random operations against a plain model: [due or None, period] per timer."""
    clock = BenchClock()
    fired: list[tuple[int, int]] = []
    timers: list[Timer] = []
    model: list[list] = []  # index = creation order

    def cb(i: int) -> Callable[[], None]:
        return lambda: fired.append((clock.now_us, i))

    for op in ops:
        now = clock.now_us
        name = op[0]
        if name == "once":
            timers.append(clock.call_later(op[1], cb(len(timers))))
            model.append([now + op[1], 0])
        elif name == "every":
            timers.append(clock.call_every(op[1], cb(len(timers)), first_at_us=now + op[2]))
            model.append([now + op[2], op[1]])
        elif not timers:
            continue
        elif name == "cancel":
            i = op[1] % len(timers)
            timers[i].cancel()
            model[i][0] = None
        elif name == "reschedule":
            i = op[1] % len(timers)
            clock.reschedule(timers[i], now + op[2])
            model[i][0] = now + op[2]
        elif name == "set_period":
            i = op[1] % len(timers)
            clock.set_period(timers[i], op[2])
            model[i] = [now + op[2], op[2]]
        if name == "advance":
            target = now + op[1]
            expected: list[tuple[int, int]] = []
            while True:
                live = [(due, i) for i, (due, _p) in enumerate(model) if due is not None]
                if not live or min(live)[0] > target:
                    break
                due, i = min(live)
                expected.append((due, i))
                model[i][0] = due + model[i][1] if model[i][1] else None
            fired.clear()
            clock.advance_to(target)
            assert fired == expected
        live_dues = [due for due, _p in model if due is not None]
        assert clock.next_due() == (min(live_dues) if live_dues else None)
        for timer, (due, _p) in zip(timers, model, strict=True):
            assert timer.due_us == due
            assert timer.active == (due is not None)


# -- examples ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("period", "step"), [(10_000, 7_919), (333, 1_000_003), (1, 997)])
def test_periodic_timer_is_drift_free_over_1e5_periods(period: int, step: int) -> None:
    clock = BenchClock()
    first = 12_345
    seen: list[int] = []
    clock.call_every(period, lambda: seen.append(clock.now_us), first_at_us=first)
    end = first + 99_999 * period
    while clock.now_us < end:
        clock.advance_to(min(end, clock.now_us + step))
    assert len(seen) == 100_000
    assert seen[0] == first and seen[-1] == end
    assert all(t == first + k * period for k, t in enumerate(seen))


def test_ties_at_one_due_time_run_in_creation_order_also_across_periods() -> None:
    clock = BenchClock()
    order: list[str] = []
    clock.call_every(10, lambda: order.append("a"))
    clock.call_every(5, lambda: order.append("b"))
    clock.call_at(10, lambda: order.append("c"))
    clock.advance_to(20)
    assert order == ["b", "a", "b", "c", "b", "a", "b"]


def test_time_never_goes_backwards() -> None:
    clock = BenchClock(start_us=100)
    with pytest.raises(ValueError):
        clock.advance_to(99)
    with pytest.raises(ValueError):
        clock.call_at(50, lambda: None)
    with pytest.raises(ValueError):
        clock.call_every(0, lambda: None)
    with pytest.raises(ValueError):
        clock.call_every(10, lambda: None, first_at_us=10)
    assert clock.advance_to(100) == 0


def test_now_during_callback_is_the_due_time_and_after_is_the_target() -> None:
    clock = BenchClock()
    seen: list[int] = []
    clock.call_at(7, lambda: seen.append(clock.now_us))
    assert clock.advance_to(1_000) == 1
    assert seen == [7] and clock.now_us == 1_000


def test_cancel_own_periodic_timer_from_its_callback() -> None:
    clock = BenchClock()
    seen: list[int] = []

    def cb() -> None:
        seen.append(clock.now_us)
        if len(seen) == 3:
            timer.cancel()

    timer = clock.call_every(10, cb)
    clock.advance_to(1_000)
    assert seen == [10, 20, 30] and not timer.active and timer.due_us is None


def test_reschedule_a_fired_one_shot_rearms_it() -> None:
    clock = BenchClock()
    seen: list[int] = []
    timer = clock.call_at(5, lambda: seen.append(clock.now_us))
    clock.advance_to(10)
    assert not timer.active
    clock.reschedule(timer, 15)
    clock.advance_to(20)
    assert seen == [5, 15]


def test_set_period_takes_effect_at_once_from_now() -> None:
    clock = BenchClock()
    seen: list[int] = []
    timer = clock.call_every(100, lambda: seen.append(clock.now_us))
    clock.advance_to(250)  # fired at 100, 200; next would be 300
    clock.set_period(timer, 30)
    clock.advance_to(340)
    assert seen == [100, 200, 280, 310, 340]
    # from inside its own callback: the new period counts from that due time
    clock2 = BenchClock()
    seen2: list[int] = []

    def cb() -> None:
        seen2.append(clock2.now_us)
        if clock2.now_us == 20:
            clock2.set_period(t2, 5)

    t2 = clock2.call_every(10, cb)
    clock2.advance_to(40)
    assert seen2 == [10, 20, 25, 30, 35, 40]


def test_callback_errors_go_to_on_error_and_the_clock_carries_on() -> None:
    errors: list[tuple[BaseException, Timer]] = []
    clock = BenchClock(on_error=lambda exc, t: errors.append((exc, t)))
    seen: list[int] = []

    def boom() -> None:
        raise RuntimeError("node bug")

    bad = clock.call_every(10, boom, name="bad")
    clock.call_every(10, lambda: seen.append(clock.now_us))
    clock.advance_to(30)
    assert seen == [10, 20, 30]
    assert len(errors) == 3 and errors[0][1] is bad


def test_without_on_error_the_exception_propagates_and_state_is_consistent() -> None:
    clock = BenchClock()

    def boom() -> None:
        raise RuntimeError("x")

    timer = clock.call_every(10, boom)
    with pytest.raises(RuntimeError):
        clock.advance_to(25)
    assert clock.now_us == 10 and timer.due_us == 20
    with pytest.raises(RuntimeError):
        clock.advance_to(25)
    assert clock.now_us == 20


def test_frequent_reschedules_do_not_grow_the_heap() -> None:
    clock = BenchClock()
    timer = clock.call_at(1_000_000, lambda: None)
    for i in range(10_000):
        clock.reschedule(timer, 1_000_000 + i)
    assert len(clock._heap) < 200
    assert clock.pending() == 1 and clock.next_due() == 1_009_999


def test_timer_of_another_clock_is_rejected() -> None:
    a, b = BenchClock(), BenchClock()
    timer = a.call_at(1, lambda: None)
    with pytest.raises(ValueError):
        b.cancel(timer)
    with pytest.raises(ValueError):
        b.reschedule(timer, 3)
