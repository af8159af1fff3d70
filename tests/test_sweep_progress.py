"""The sweep's progress line: runs done / total, elapsed time, the time left from the done runs' steps/s."""

import threading
from pathlib import Path

from synthetic_runs import write_run

import sweep


def spec(seed: int, steps: int = 1000) -> sweep.RunSpec:
    return sweep.RunSpec("ToyTarget-v0", "gaussian", seed, 0.5, 2.0, 0.01, steps)


def result(seed: int, status: str, seconds: float, steps: int = 1000) -> sweep.Result:
    return sweep.Result(spec(seed, steps), status, Path("log"), seconds)


def test_eta_is_the_steps_left_over_the_done_runs_throughput_times_the_busy_workers():
    # Two done runs of 1000 steps in 10 s each: 100 steps/s a worker. A failed or skipped run says nothing.
    finished = [result(1, "done", 10), result(2, "done", 10), result(3, "failed", 1), result(4, "skipped", 0)]
    left = [spec(s) for s in range(5, 10)]
    assert sweep.eta_seconds(finished, left, workers=2) == 5000 / 200
    assert sweep.eta_seconds(finished, left[:1], workers=2) == 1000 / 100  # one run left: one worker busy
    assert sweep.eta_seconds(finished, [spec(5, 4000)], workers=1) == 40  # a longer run, by its steps
    # Throughput is total steps over total seconds, not a mean of rates.
    assert sweep.eta_seconds([result(1, "done", 10), result(2, "done", 30, 3000)], left, 1) == 5000 / 100
    assert sweep.eta_seconds(finished[2:], left, workers=2) is None  # no run done yet
    assert sweep.eta_seconds(finished, [], workers=2) == 0.0


def test_hms():
    hms = [sweep.hms(s) for s in (0, 59.6, 3725.4, 360000)]
    assert hms == ["00:00:00", "00:01:00", "01:02:05", "100:00:00"]


class FakeBackend:
    """Returns each pack's results, (status, seconds) by seed, once the lines of the packs before are
    logged (line_logged): run_all would otherwise see several finish in one wait and log them in any order."""

    def __init__(self, logdir, outcomes):
        self.logdir, self.outcomes = logdir, outcomes
        self.turn = threading.Condition()
        self.handed = self.logged = 0

    def line_logged(self):
        with self.turn:
            self.logged += 1
            self.turn.notify_all()

    def run(self, pack):
        with self.turn:
            self.turn.wait_for(lambda: self.logged >= self.handed)
            self.handed += len(pack.specs)
        return [self.result(s, *self.outcomes[s.seed], sweep.log_path(self.logdir, pack)) for s in pack.specs]

    @staticmethod
    def result(s, status, seconds, log):
        return sweep.Result(s, status, log, seconds, "exit code 1" if status == "failed" else "")


def run_logged(backend, specs, clock, pack=1):
    lines = []

    def log(line):
        lines.append(line)
        if line.startswith("["):
            backend.line_logged()

    results = sweep.run_all(specs, backend, 1, log=log, clock=clock, pack=pack)
    return results, lines


def test_run_all_prints_elapsed_time_and_eta_on_a_fake_clock(tmp_path):
    write_run(
        tmp_path / spec(1).run_id, "ToyTarget-v0", "gaussian", 1, total_timesteps=1000
    )  # complete: skipped
    backend = FakeBackend(tmp_path, {2: ("failed", 2), 3: ("done", 10), 4: ("done", 30)})
    clock = iter([100.0, 102.0, 112.0, 142.0]).__next__  # the start, then one reading per finished run
    results, lines = run_logged(backend, [spec(s) for s in (1, 2, 3, 4)], clock)
    assert [r.status for r in results] == ["skipped", "failed", "done", "done"]
    assert lines == [
        "4 runs: 1 already complete, 3 to run with 1 workers",
        f"[2/4] failed: {spec(2).run_id} (2s) exit code 1 | elapsed 00:00:02 | ETA n/a",
        f"[3/4] done: {spec(3).run_id} (10s) | elapsed 00:00:12 | ETA ~00:00:10",  # 1000 steps left at 100/s
        f"[4/4] done: {spec(4).run_id} (30s) | elapsed 00:00:42 | ETA ~00:00:00",
    ]


def test_packed_runs_count_and_time_per_seed(tmp_path):
    """Seeds 2-3 and 4-5 in two processes of 20 s each: a line per seed, and the ETA after the first
    pack counts both seeds of the second in flight (2000 steps at 2 x 50 steps/s), not one."""
    write_run(tmp_path / spec(1).run_id, "ToyTarget-v0", "gaussian", 1, total_timesteps=1000)  # skipped
    backend = FakeBackend(tmp_path, {2: ("done", 20), 3: ("done", 20), 4: ("done", 20), 5: ("failed", 20)})
    clock = iter([100.0, 120.0, 120.0, 140.0, 140.0]).__next__
    results, lines = run_logged(backend, [spec(s) for s in range(1, 6)], clock, pack=2)
    assert sorted((r.spec.seed, r.status) for r in results) == [
        (1, "skipped"), (2, "done"), (3, "done"), (4, "done"), (5, "failed")]  # fmt: skip
    assert lines == [
        "5 runs: 1 already complete, 4 to run with 1 workers (2 trainer processes of up to 2 seeds)",
        f"[2/5] done: {spec(2).run_id} (20s) | elapsed 00:00:20 | ETA ~00:00:20",
        f"[3/5] done: {spec(3).run_id} (20s) | elapsed 00:00:20 | ETA ~00:00:20",
        f"[4/5] done: {spec(4).run_id} (20s) | elapsed 00:00:40 | ETA ~00:00:00",
        f"[5/5] failed: {spec(5).run_id} (20s) exit code 1 | elapsed 00:00:40 | ETA ~00:00:00",
    ]
