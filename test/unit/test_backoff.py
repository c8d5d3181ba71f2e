"""insertion_driver.backoff: the waits of one outage double up to the cap, and the attempt
whose wait would end past the deadline gives up."""

from insertion_driver.backoff import Backoff


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_waits_double_to_the_cap_then_give_up_at_the_deadline():
    clock = FakeClock()
    backoff = Backoff(0.05, 0.4, 2.0, clock=clock)
    waits = []
    while (wait := backoff.next_wait()) is not None:
        waits.append(wait)
        clock.now += wait                       # the attempt itself takes no time here
    assert waits[:5] == [0.05, 0.1, 0.2, 0.4, 0.4]
    assert sum(waits) <= 2.0 < sum(waits) + 0.4
    assert backoff.failures == len(waits) + 1
    assert abs(backoff.waited_s - sum(waits)) < 1e-9


def test_a_slow_attempt_counts_against_the_deadline():
    clock = FakeClock()
    backoff = Backoff(0.05, 1.0, 1.0, clock=clock)
    assert backoff.next_wait() == 0.05
    clock.now += 0.99                           # an open() that hung for almost a second
    assert backoff.next_wait() is None
