"""`modqn bench train`'s timers, on a fake clock: which calls count, and what each returns."""

import types

import pytest

from modqn.apps.bench import train_bench


class FakeClock:
    """`time.perf_counter` that only moves when a timed call says how long it took."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now

    def call_taking(self, durations_ms, log=None, name=None):
        """A call whose successive calls take `durations_ms`, one after the other."""
        durations = iter(durations_ms)

        def call():
            if log is not None:
                log.append(name)
            self.now += next(durations) / 1e3
            return 0

        return call


@pytest.fixture
def clock(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(train_bench, "time", types.SimpleNamespace(perf_counter=clock.perf_counter))
    return clock


def test_time_ms_drops_the_compiling_call_and_takes_the_median(clock):
    calls = []
    fn = clock.call_taking([900.0, 5.0, 1.0, 3.0], calls, "x")
    assert train_bench._time_ms(fn, repeats=3) == pytest.approx(3.0)
    assert len(calls) == 4


def test_best_ms_takes_the_shortest_of_its_calls_and_no_warm_up(clock):
    calls = []
    assert train_bench.best_ms(clock.call_taking([4.0, 2.0, 7.0], calls, "x")) == pytest.approx(2.0)
    assert len(calls) == 3


def test_seeds_ms_per_seed_interleaves_the_counts_and_divides_by_them(clock, monkeypatch):
    log = []
    # Per call, after the 2 warm-ups: 3 rounds x 3 calls; n seeds take n x (the round's cost);
    # "u" is one seed's update without vmap, timed in the same rounds.
    rounds_ms = {"u": [9, 8, 13], 1: [10, 12, 14], 2: [22, 20, 30], 4: [44, 48, 40]}

    def fake_call(config, n):
        durations = [1000.0, 1000.0]  # two warm-up calls (compiling, then first run)
        for cost in rounds_ms[n]:
            durations += [cost, cost + 1.0, cost + 2.0]  # best of 3 is `cost`
        return clock.call_taking(durations, log, n)

    monkeypatch.setattr(train_bench, "seeds_update_call", fake_call)
    monkeypatch.setattr(train_bench, "update_call", lambda config: fake_call(config, "u"))
    per_seed = train_bench._seeds_ms_per_seed(None, (1, 2, 4), rounds=3)
    assert per_seed == {
        "unbatched": pytest.approx(9.0),
        "1": pytest.approx(12.0),
        "2": pytest.approx(11.0),
        "4": pytest.approx(11.0),
    }
    assert log[:8] == ["u", "u", 1, 1, 2, 2, 4, 4]
    assert log[8:] == ["u", "u", "u", 1, 1, 1, 2, 2, 2, 4, 4, 4] * 3


def test_pinned_all_at_once_needs_two_cores(monkeypatch):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0})
    assert train_bench.pinned_all_at_once("_update_worker", "VALID") is None


def test_efficiency_is_achieved_gflops_over_the_matmul_rate():
    # 1.5 GFLOP in 15 ms is 100 GFLOP/s; two such processes at once, 200.
    assert train_bench.efficiency(1.5, [15.0], 200.0) == pytest.approx(0.5)
    assert train_bench.efficiency(1.5, [15.0, 30.0], 200.0) == pytest.approx(0.75)


def test_efficiency_rounds_divide_each_update_by_its_own_rounds_matmul(clock, monkeypatch):
    log = []
    size = 1000  # a product of 2 GFLOP: 10 ms is 200 GFLOP/s
    # Per round, the best of 3 calls. Matmul rates 200, 100, 100 GFLOP/s; the update (1.5
    # GFLOP) at 100, 100, 50: per-round efficiencies 0.5, 1.0, 0.5, median 0.5, where the
    # ratio of the medians (100 over 100) would say 1.0.
    matmul_ms = [10.0, 20.0, 20.0]
    update_ms = [15.0, 15.0, 30.0]

    def calls_of(per_round, name):
        durations = [1000.0, 1000.0]  # two warm-up calls
        for cost in per_round:
            durations += [cost + 1.0, cost, cost + 2.0]
        return clock.call_taking(durations, log, name)

    monkeypatch.setattr(train_bench, "matmul_call", lambda size: calls_of(matmul_ms, "matmul"))
    scan = calls_of([4 * t for t in update_ms], "scan")  # 4 updates per call
    measured = train_bench.efficiency_rounds(
        {"alone": (calls_of(update_ms, "alone"), 1), "in_loop": (scan, 4)}, 1.5, 3, size
    )
    assert measured["matmul"]["gflops"] == pytest.approx(100.0)
    for name in ("alone", "in_loop"):
        assert measured[name]["ms"] == pytest.approx(15.0)
        assert measured[name]["efficiency"] == pytest.approx(0.5)
    assert log[:6] == ["alone", "alone", "scan", "scan", "matmul", "matmul"]
    assert log[6:] == (["matmul"] * 3 + ["alone"] * 3 + ["scan"] * 3) * 3


def test_a_pinned_update_worker_times_its_own_cores_matmul():
    # The worker's figures come back through its stdout as JSON: its update's ms and the
    # matmul rate of its own core(s), timed beside the update.
    (figures,) = train_bench.pinned_at_once("_update_worker", [["VALID", "0"]])
    assert set(figures) == {"ms", "matmul_gflops"}
    assert figures["ms"] > 0 and figures["matmul_gflops"] > 0
