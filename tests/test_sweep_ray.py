"""The sweep's Ray backend (tests/test_sweep.py has the rest of the sweep): a file of its own, so that the
suite's workers (pytest-xdist, a file each) share the sweep's tests; its local Ray instance starts once."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
import types

import pytest
from test_sweep import ACCEPT_IF_DIRTY, FAKE, SPEC, SWEEP, _status

from tgppo import sweep

# --------------------------------------------------------------------------- ray backend


def test_ray_backend_without_ray_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    args = ["table1", "--envs", "ToyTarget-v0", "--seeds", "1", "--backend", "ray", "--logdir", str(tmp_path)]
    with pytest.raises(SystemExit, match=r'pip install -e "\.\[ray\]"'):
        sweep.main(args)
    assert not any(tmp_path.iterdir())  # nothing was started


def test_a_lost_ray_task_fails_only_the_seeds_not_finished(tmp_path):
    """A Ray error for a pack (its worker died): the seeds whose summaries are complete are done, a diverged
    one is diverged; only the others failed. Through RayBackend.run, with a stand-in for ray."""
    from synthetic_runs import write_run

    specs = [dataclasses.replace(SPEC, seed=s) for s in (1, 2, 3, 4, 5)]
    for s, status in [(1, "complete"), (2, "diverged"), (3, "interrupted")]:
        write_run(tmp_path / specs[s - 1].run_id, "ToyTarget-v0", "gaussian", s, total_timesteps=256,
                  status=status, diverged={"update": 3} if status == "diverged" else None)  # fmt: skip
    write_run(tmp_path / specs[4].run_id, "ToyTarget-v0", "gaussian", 5, total_timesteps=256, sigma_init=0.3)

    class RayError(Exception):
        pass

    def get(ref):
        raise RayError("the worker died")

    fake_ray = types.SimpleNamespace(
        get=get, exceptions=types.SimpleNamespace(RayError=RayError, TaskCancelledError=KeyboardInterrupt)
    )
    backend = object.__new__(sweep.RayBackend)  # without ray.init
    backend.ray, backend.logdir, backend.trainer = fake_ray, tmp_path, FAKE.split()
    backend.stopping, backend._refs, backend._lock = threading.Event(), set(), threading.Lock()
    backend._task = types.SimpleNamespace(remote=lambda *args: "ref")
    results = backend.run(sweep.Pack(tuple(specs)))
    assert [(r.spec.seed, r.status) for r in results] == [
        (1, "done"), (2, "diverged"), (3, "failed"), (4, "failed"), (5, "failed")]  # fmt: skip
    details = [r.detail for r in results]
    assert details[0] == "" and details[1] == "ray task failed: RayError, {'update': 3}"
    assert details[2] == "ray task failed: RayError; the seed's run: status 'interrupted'"
    assert details[3] == "ray task failed: RayError; the seed's run: no summary.json"
    assert (
        details[4] == "ray task failed: RayError; the seed's run: sigma_init 0.3, not 0.5"
    )  # another cell's
    assert all(r.log == sweep.log_path(tmp_path, sweep.Pack(tuple(specs))) for r in results)


@pytest.fixture(scope="module")
def ray_cluster():
    """A small local Ray instance in this process, for the sweeps to join with --address."""
    ray = pytest.importorskip("ray")
    sigterm = signal.getsignal(signal.SIGTERM)
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()
    signal.signal(signal.SIGTERM, sigterm)  # ray.init installed its own


TINY = ["--total-timesteps", "512", "--", "--num-steps", "128", "--num-minibatches", "4"]


def _ray_sweep(logdir, *args, env=None, **kw):
    cmd = [*SWEEP, "table1", "--backend", "ray", "--logdir", str(logdir)]
    cmd += args
    env = {**{k: v for k, v in os.environ.items() if k != "TGPPO_TRAINER"}, **(env or {})}
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=False, **kw)


def test_ray_backend_runs_resumes_and_reports_like_local(ray_cluster, tmp_path, capsys):
    """The real trainer on the toy task as Ray tasks on an existing cluster (--address)."""
    # --pack 1: the real trainer, which does not take --num-seeds until the trainer side of packs is merged.
    grid = ["--envs", "ToyTarget-v0,NoSuchEnv-v0", "--methods", "gaussian", "--seeds", "1-2", "--pack", "1"]
    first = _ray_sweep(tmp_path, "--address", ray_cluster, *grid, *TINY)
    assert first.returncode == 1, first.stdout + first.stderr
    assert "4 runs: 0 already complete, 4 to run with 2 workers" in first.stdout  # the cluster's 2 CPUs
    assert "2 done, 0 skipped, 2 failed" in first.stdout
    for seed in (1, 2):  # the nodes wrote the runs and the logs into the shared --logdir
        run = tmp_path / f"ToyTarget-v0__gaussian_T512_num-minibatches4_num-steps128__s{seed}"
        summary = json.loads((run / "summary.json").read_text())
        assert summary["status"] == "complete" and summary["global_step"] == 512
        failed = f"NoSuchEnv-v0__gaussian_T512_num-minibatches4_num-steps128__s{seed}"
        failed_log = tmp_path / "logs" / f"{failed}.log"
        assert f"failed: {failed} (exit code 1); log: {failed_log}" in first.stdout
        assert "unknown environment 'NoSuchEnv-v0'" in failed_log.read_text()
    # Resume: an interrupted run is redone, complete ones are skipped.
    (tmp_path / "ToyTarget-v0__gaussian_T512_num-minibatches4_num-steps128__s1" / "summary.json").write_text(
        json.dumps({"status": "interrupted", "total_timesteps": 512})
    )
    grid[1] = "ToyTarget-v0"
    grid += ACCEPT_IF_DIRTY
    second = _ray_sweep(tmp_path, "--address", ray_cluster, *grid, *TINY)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "1 done, 1 skipped, 0 failed" in second.stdout
    assert _status(tmp_path, "ToyTarget-v0__gaussian_T512_num-minibatches4_num-steps128__s1") == "complete"
    # --dry-run lists the runs exactly as the local backend does, without Ray.
    dry = ["table1", *grid, "--logdir", str(tmp_path), "--dry-run"]
    assert sweep.main([*dry, *TINY]) == 0
    local = capsys.readouterr().out
    assert sweep.main([*dry, "--backend", "ray", "--address", "nowhere:1", *TINY]) == 0
    assert capsys.readouterr().out == local
    assert local.endswith("2 runs (2 complete, 0 to run in 0 trainer processes)\n")


def test_ray_backend_starts_a_local_instance_and_ctrl_c_stops_its_runs(ray_cluster, tmp_path):
    """Without --address the sweep starts (and stops) a Ray instance of -j CPUs; Ctrl-C cancels
    the tasks, whose trainers write their interrupted summaries, and the next sweep resumes."""
    grid = ["--envs", "ToyTarget-v0", "--methods", "gaussian", "--seeds", "1-3", "--total-timesteps", "256"]
    grid += ["--pack", "1"]  # a task per run: the third is queued when Ctrl-C comes
    cmd = [*SWEEP, "table1", *grid, "--backend", "ray", "-j", "2"]
    proc = subprocess.Popen(
        [*cmd, "--logdir", str(tmp_path)],
        env=dict(os.environ, TGPPO_TRAINER=FAKE, FAKE_SLEEP="60"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    logs = tmp_path / "logs"
    deadline = time.time() + 120  # Ray's start takes a few seconds
    while time.time() < deadline:
        started = list(logs.glob("*.log")) if logs.exists() else []
        if len(started) == 2 and all("fake trainer" in p.read_text() for p in started):
            break
        time.sleep(0.2)
    else:
        proc.kill()
        pytest.fail("the fake trainers never started: " + proc.communicate()[0])
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert time.time() - t0 < sweep.GRACE_SECONDS  # the trainers took the SIGINT, not the SIGKILL
    assert proc.returncode == 130, out
    assert "0 done, 0 skipped, 0 failed, 0 diverged, 3 interrupted" in out
    assert (
        sorted(_status(tmp_path, f"ToyTarget-v0__gaussian_T256__s{s}") for s in (1, 2)) == ["interrupted"] * 2
    )
    assert not (tmp_path / "ToyTarget-v0__gaussian_T256__s3").exists()  # cancelled before it started
    again = _ray_sweep(tmp_path, "--address", ray_cluster, *grid, env={"TGPPO_TRAINER": FAKE})
    assert "3 done, 0 skipped" in again.stdout, again.stdout + again.stderr


def test_ray_backend_runs_a_task_per_pack(ray_cluster, tmp_path):
    """Seeds 1-2 in one task and 3 in another; seed 2 fails alone and its rerun is a one-seed task."""
    grid = ["--envs", "ToyTarget-v0", "--methods", "gaussian", "--seeds", "1-3", "--total-timesteps", "256"]
    grid += ["--address", ray_cluster, "--pack", "2"]
    # The cluster's workers have this process's environment, not the sweep's: the switch goes in the command.
    first = _ray_sweep(tmp_path, *grid, env={"TGPPO_TRAINER": f"env FAKE_FAIL_SEEDS=2 {FAKE}"})
    assert first.returncode == 1, first.stdout + first.stderr
    assert "3 runs: 0 already complete, 3 to run with 2 workers (2 trainer processes of up to 2 seeds)" \
        in first.stdout  # fmt: skip
    assert "2 done, 0 skipped, 1 failed" in first.stdout
    log = tmp_path / "logs" / "ToyTarget-v0__gaussian_T256__s1-2.log"
    assert f"failed: ToyTarget-v0__gaussian_T256__s2 (exit code 1, RuntimeError: fake failure); log: {log}" \
        in first.stdout  # fmt: skip
    assert "--seed 1 --num-seeds 2" in log.read_text()
    assert [_status(tmp_path, f"ToyTarget-v0__gaussian_T256__s{s}") for s in (1, 2, 3)] == [
        "complete", "failed", "complete"]  # fmt: skip
    again = _ray_sweep(tmp_path, *grid, env={"TGPPO_TRAINER": FAKE})
    assert again.returncode == 0 and "1 done, 2 skipped" in again.stdout, again.stdout + again.stderr
    assert "--num-seeds" not in (tmp_path / "logs" / "ToyTarget-v0__gaussian_T256__s2.log").read_text()
