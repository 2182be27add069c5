"""The execution layer (vpenv.execution, docs/DESIGN.md section 13): local processes and Ray give
the same results in the same order; a worker that dies mid-task is retried (local pool and Ray); resumable
builds resume under either engine; ``--engine ray`` without Ray names the extra to install."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest
from _env_helpers import SMALL
from _execution_jobs import (
    OffsetCounter,
    add_offset,
    counted_offset,
    exit_always,
    fail_on_three,
    init_offset,
    init_that_fails,
    node_after_a_second,
)
from _maps_helpers import TINY_BUILD

from vpenv.cli import main
from vpenv.execution import LocalEngine, make_engine
from vpenv.experiments.evaluate import evaluate_policies
from vpenv.maps.build import BuildConfig, build_records
from vpenv.maps.data import MapRecords

TESTS = Path(__file__).resolve().parent
#: A small build: 2 objects x 3 views (one object per task, so 2 Ray tasks); ``exposure_samples``
#: as the CLI's, so that ``vpenv maps build`` with the same options resumes its parts.
BUILD = BuildConfig(**{**TINY_BUILD, "views": 3, "exposure_samples": 100})
BUILD_ARGS = [
    "maps", "build", "--object-set", BUILD.object_set, "--views", str(BUILD.views),
    "--max-objects", str(BUILD.max_objects), "--image-size", f"{BUILD.width}x{BUILD.height}",
    "--num-samples", str(BUILD.num_samples), "--exposure-grasps", str(BUILD.exposure_grasps), "--no-progress",
]  # fmt: skip
#: A small evaluation: 4 episodes of 2 policies (2 Ray tasks of 2 episodes with 2 workers).
POLICIES = ["random", "head-on"]
EPISODES = 4

# -- what the tests compare ----------------------------------------------------------------------
RECORD_ARRAYS = (
    "det_theta", "det_phi", "det_score", "det_label", "det_object", "det_view",
    "exp_theta", "exp_phi", "exp_object", "exp_positives", "exp_true_positives",
)  # fmt: skip


def assert_same_records(a: MapRecords, b: MapRecords) -> None:
    """Bit-identical arrays and object lists (the per-object timings apart)."""
    for name in RECORD_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name
    assert list(a.object_names) == list(b.object_names)
    assert list(a.object_views) == list(b.object_views) and list(a.object_gt_grasps) == list(b.object_gt_grasps)
    assert a.meta["threshold"] == b.meta["threshold"]


def comparable_results(res: dict) -> str:
    """An evaluation as JSON without the timings and the record of how it ran (engine, workers)."""
    config = {k: v for k, v in res["config"].items() if k not in ("engine", "workers")}
    episodes = {
        name: [{k: v for k, v in r.items() if k not in ("act_ms", "step_ms")} for r in recs]
        for name, recs in res["episodes"].items()
    }
    rest = {k: v for k, v in res.items() if k not in ("config", "episodes", "wall_s")}
    return json.dumps({"config": config, "episodes": episodes, **rest}, sort_keys=True, allow_nan=False)


def _evaluate(engine=None):
    return evaluate_policies(SMALL, POLICIES, episodes=EPISODES, seed=5, progress=False, engine=engine)


@pytest.fixture(scope="module")
def local_build(tmp_path_factory):
    """The small build with one local worker (this process): the reference."""
    parts = tmp_path_factory.mktemp("local") / "maps.parts"
    records, stats = build_records(BUILD, parts, workers=1, progress=False)
    assert stats["engine"] == "local" and stats["workers"] == 1
    return records, parts


@pytest.fixture(scope="module")
def local_evaluation():
    return _evaluate()


# -- the local engine ----------------------------------------------------------------------------
def test_local_engine_runs_init_once_per_process_and_keeps_input_order():
    items = list(range(7))
    here = LocalEngine(1).map(add_offset, items, init=init_offset, initargs=(100,))
    assert [r for r, _ in here] == [100 + x for x in items] and {p for _, p in here} == {os.getpid()}
    done = []
    pool = LocalEngine(2).map(add_offset, items, init=init_offset, initargs=(10,), progress=done.append)
    assert [r for r, _ in pool] == [10 + x for x in items]
    assert os.getpid() not in {p for _, p in pool} and sum(done) == len(items)


def _runs_per_process(results) -> dict[int, list[int]]:
    """pid -> the state's item counts, in item order."""
    runs: dict[int, list[int]] = {}
    for _, pid, count in results:
        runs.setdefault(pid, []).append(count)
    return runs


def test_init_state_goes_to_the_work_function_once_per_process_and_is_closed_here():
    items = list(range(7))
    closed: list[int] = []
    here = LocalEngine(1).map(counted_offset, items, init=OffsetCounter, initargs=(100, closed), pass_state=True)
    assert here == [(100 + x, os.getpid(), x + 1) for x in items]
    assert closed == [len(items)]  # the engine closed the state it built in this process, once
    pool = LocalEngine(2).map(counted_offset, items, init=OffsetCounter, initargs=(10,), pass_state=True)
    assert [r for r, _, _ in pool] == [10 + x for x in items]
    runs = _runs_per_process(pool)
    assert os.getpid() not in runs and all(counts == list(range(1, len(counts) + 1)) for counts in runs.values())
    with pytest.raises(ValueError, match="pass_state=True needs an init"):
        LocalEngine(1).map(counted_offset, items, pass_state=True)


def test_local_pool_replaces_a_worker_that_dies_and_gives_the_same_results(tmp_path):
    """The first task kills its worker (os._exit) after its item, before returning it: the pool
    breaks, a new one runs every item that had not returned, and the results are unchanged."""
    items = list(range(6))
    marker = tmp_path / "crashed"
    engine = LocalEngine(2, crash_once=str(marker))
    out = engine.map(add_offset, items, init=init_offset, initargs=(10,))
    assert marker.is_file() and engine.restarts == 1
    assert [r for r, _ in out] == [10 + x for x in items]


def test_local_pool_that_breaks_while_a_task_is_submitted_starts_again(monkeypatch):
    """A worker can die between two results: the pool then refuses the next task at ``submit``
    (not at a result). The engine starts a new pool there too, and the results are unchanged."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    calls = {"n": 0}
    original = ProcessPoolExecutor.submit

    def submit(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # the third task finds the pool broken
            raise BrokenProcessPool("a child process terminated abruptly")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(ProcessPoolExecutor, "submit", submit)
    items = list(range(6))
    engine = LocalEngine(2)
    out = engine.map(add_offset, items, init=init_offset, initargs=(10,))
    assert engine.restarts == 1 and calls["n"] > len(items)  # the live tasks were submitted again
    assert [r for r, _ in out] == [10 + x for x in items]


def test_local_pool_gives_up_on_an_item_that_always_kills_its_worker():
    engine = LocalEngine(2, max_retries=1)
    with pytest.raises(RuntimeError, match="died 2 times; gave up after 1 retries"):
        engine.map(exit_always, range(2))
    assert engine.restarts == 1
    with pytest.raises(ValueError, match="item 3 is bad"):  # an item's own error is not retried
        LocalEngine(2).map(fail_on_three, range(5))


def test_a_failing_init_in_the_local_pool_raises_its_own_error_without_retries():
    engine = LocalEngine(2)
    with pytest.raises(ValueError, match="the model does not fit the env"):
        engine.map(add_offset, range(4), init=init_that_fails, initargs=("the model does not fit the env",))
    assert engine.restarts == 0


def test_maps_build_same_on_a_local_pool_whose_worker_dies(local_build, tmp_path):
    marker = tmp_path / "crashed"
    engine = LocalEngine(2, crash_once=str(marker))
    records, stats = build_records(BUILD, tmp_path / "fault.parts", progress=False, engine=engine)
    assert marker.is_file() and engine.restarts == 1 and stats["collected"] == 2
    assert_same_records(local_build[0], records)


def test_stop_keeps_the_first_items_and_always_runs_one():
    calls = []
    out = LocalEngine(1).map(add_offset, range(5), init=init_offset, initargs=(0,), stop=lambda: bool(calls.append(1)))
    assert [r for r, _ in out] == [0, 1, 2, 3, 4]
    out = LocalEngine(1).map(add_offset, range(5), init=init_offset, initargs=(0,), stop=lambda: True)
    assert [r for r, _ in out] == [0]


def test_engine_arguments_are_checked(tmp_path, capsys):
    code = main(["evaluate", "--engine", "local", "--workers", "0", "--out", str(tmp_path / "ev"), "--no-progress"])
    assert code == 2 and "--workers must be >= 1 with --engine local" in capsys.readouterr().err
    with pytest.raises(ValueError, match="engine must be one of"):
        make_engine("dask")
    with pytest.raises(ValueError, match="--address is for --engine ray"):
        make_engine("local", address="auto")
    with pytest.raises(ValueError, match="workers"):
        LocalEngine(0)
    with pytest.raises(ValueError, match="chunk"):
        LocalEngine(1).map(add_offset, [1], chunk=0)


def test_engine_ray_without_ray_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ImportError, match=r'pip install "vpenv\[ray\]"'):
        make_engine("ray", workers=2)
    code = main(["maps", "build", "--engine", "ray", "--out", str(tmp_path / "m.npz"), "--no-progress"])
    assert code == 2 and 'pip install "vpenv[ray]"' in capsys.readouterr().err
    assert not (tmp_path / "m.parts").exists()


# -- Ray on a local instance (one for the module) ------------------------------------------------
@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        ray.shutdown()
    # the workers import this module for the toy jobs (vpenv itself is installed)
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        logging_level="WARNING",
        runtime_env={"env_vars": {"PYTHONPATH": str(TESTS)}},
    )
    yield ray
    ray.shutdown()


def test_ray_engine_keeps_input_order_in_batches_and_reraises(ray_local):
    engine = make_engine("ray", workers=2)
    items = list(range(9))
    done = []
    out = engine.map(add_offset, items, init=init_offset, initargs=(1000,), chunk=3, progress=done.append)
    assert [r for r, _ in out] == [1000 + x for x in items]
    assert done == [3, 3, 3] and os.getpid() not in {p for _, p in out}
    # chunk is lowered so that both workers get items
    assert [r for r, _ in engine.map(add_offset, [1, 2], init=init_offset, initargs=(0,), chunk=8)] == [1, 2]
    with pytest.raises(ValueError, match="item 3 is bad"):  # a task's error comes back as itself
        engine.map(fail_on_three, range(5))
    engine.close()
    assert ray_local.is_initialized()  # an instance the engine did not start stays up


def test_ray_workers_hand_their_init_state_to_the_work_function_and_build_it_anew_per_map(ray_local):
    engine = make_engine("ray", workers=2)
    for offset in (10, 20):  # the second map's workers start from a fresh state
        out = engine.map(counted_offset, range(6), init=OffsetCounter, initargs=(offset,), pass_state=True, chunk=2)
        assert [r for r, _, _ in out] == [offset + x for x in range(6)]
        assert all(counts == list(range(1, len(counts) + 1)) for counts in _runs_per_process(out).values())
    engine.close()


def test_maps_build_same_on_ray_with_two_workers_and_a_worker_that_dies(ray_local, local_build, tmp_path):
    from vpenv.execution import RayEngine

    records, stats = build_records(BUILD, tmp_path / "ray.parts", progress=False, engine=RayEngine(workers=2))
    assert stats["engine"] == "ray" and stats["workers"] == 2 and stats["collected"] == 2
    assert_same_records(local_build[0], records)
    # the first task kills its worker (os._exit) before it returns: Ray retries it
    marker = tmp_path / "crashed"
    engine = RayEngine(workers=2, crash_once=str(marker))
    faulty, _ = build_records(BUILD, tmp_path / "fault.parts", progress=False, engine=engine)
    assert marker.is_file()
    assert_same_records(local_build[0], faulty)


def test_maps_build_command_resumes_local_parts_on_ray(ray_local, local_build, tmp_path):
    import shutil

    parts = tmp_path / "maps.parts"
    shutil.copytree(local_build[1], parts)
    (parts / "001.npz").unlink()  # as if the local build had been killed after its first object
    out = tmp_path / "maps.npz"
    code = main([*BUILD_ARGS, "--engine", "ray", "--workers", "2", "--out", str(out), "--parts", str(parts)])
    assert code == 0 and (parts / "001.npz").is_file()
    resumed = MapRecords.load(tmp_path / "maps.records.npz")
    assert resumed.meta["engine"] == "ray" and "--engine ray" in resumed.meta["command"]
    assert_same_records(local_build[0], resumed)


def test_evaluate_same_on_ray_with_two_workers(ray_local, local_evaluation):
    res = _evaluate(make_engine("ray", workers=2))
    assert res["config"]["engine"] == "ray" and res["config"]["workers"] == 2
    assert local_evaluation["config"]["engine"] == "local" and local_evaluation["config"]["workers"] == 1
    assert comparable_results(res) == comparable_results(local_evaluation)


def test_scale_bench_prints_the_three_runs_and_their_ratios(ray_local, tmp_path, capsys):
    from vpenv.bench.__main__ import main as bench_main

    out = tmp_path / "scale.json"
    args = ["scale", "--objects", "2", "--views", "1", "--image-size", "80x60", "--num-samples", "20"]
    assert bench_main([*args, "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "local x1" in printed and "local x2" in printed and "ray x2" in printed
    assert "ray x2 / local x2 wall time" in printed and "identical records on every engine: yes" in printed
    figures = json.loads(out.read_text())
    assert [r["run"] for r in figures["rows"]] == ["local x1", "local x2", "ray x2"]
    assert figures["rows"][0]["speedup_over_local_x1"] == 1.0 and figures["identical_records"]
    projection = figures["projection"]  # 75 object items on 10 nodes of this machine's CPUs
    assert projection["items"] == 75 and projection["nodes"] == 10 and "projection, paper scale" in printed
    per_view = figures["rows"][0]["worker_s"] / 2
    assert projection["per_view_s"] == pytest.approx(per_view)
    assert projection["one_worker_h"] == pytest.approx(75 * 80 * per_view / 3600)
    assert projection["wall_min"] >= projection["waves"] * 80 * per_view / 60 - 1e-9
    assert ray_local.is_initialized()  # the bench used the running instance and left it up


# -- a simulated two-node cluster (last: it replaces the module's local instance) ----------------
@pytest.mark.slow
def test_two_node_cluster_uses_both_nodes_and_gives_the_same_results(local_build, local_evaluation, tmp_path):
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, runtime_env={"env_vars": {"PYTHONPATH": str(TESTS)}})
        deadline = time.monotonic() + 60
        while ray.cluster_resources().get("CPU", 0) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)  # the second node's CPU reaches the driver's view of the cluster
        engine = make_engine("ray")  # every CPU of the cluster: one on each node
        assert engine.workers == 2
        assert len(set(engine.map(node_after_a_second, range(4)))) == 2
        records, stats = build_records(BUILD, tmp_path / "cluster.parts", progress=False, engine=engine)
        assert stats["workers"] == 2
        assert_same_records(local_build[0], records)
        assert comparable_results(_evaluate(engine)) == comparable_results(local_evaluation)
    finally:
        ray.shutdown()
        cluster.shutdown()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_local_pool_workers_die_with_a_killed_job(tmp_path):
    """A job killed mid-item (SIGKILL: no cleanup runs) leaves no pool worker burning a CPU."""
    import signal
    import subprocess

    script = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "from _execution_jobs import record_pid_and_sleep\n"
        "from vpenv.execution import LocalEngine\n"
        "if __name__ == '__main__':\n"
        "    LocalEngine(2).map(record_pid_and_sleep, [(sys.argv[2], 60.0), (sys.argv[2], 60.0)])\n"
    )
    job = subprocess.Popen([sys.executable, "-c", script, str(TESTS), str(tmp_path)])
    try:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("*.pid"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        pids = [int(p.stem) for p in tmp_path.glob("*.pid")]
        assert len(pids) == 2, "the workers did not start"
        job.send_signal(signal.SIGKILL)
        job.wait(10)

        def alive(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            return True

        deadline = time.monotonic() + 10
        while any(alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(p) for p in pids), "a pool worker outlived its killed job"
    finally:
        if job.poll() is None:
            job.kill()


def test_scale_projection_runs_object_items_in_waves():
    from vpenv.bench.scale import project

    figures = {
        "config": {"objects": 12, "views": 8},
        "rows": [
            {"run": "local x1", "workers": 1, "worker_s": 96.0, "speedup_over_local_x1": 1.0},
            {"run": "ray x2", "workers": 2, "worker_s": 100.0, "speedup_over_local_x1": 1.8},
        ],
    }
    p = project(figures, nodes=4, cpus=2)  # 8 workers: ceil(75 / 8) = 10 waves of one 80-view object
    assert p["per_view_s"] == 1.0 and p["efficiency"] == pytest.approx(0.9) and p["waves"] == 10
    assert p["wall_min"] == pytest.approx(10 * 80 / 0.9 / 60) and p["one_worker_h"] == pytest.approx(75 * 80 / 3600)
    wide = project(figures, nodes=10, cpus=16)  # more workers than items: one wave, 75 busy
    assert wide["waves"] == 1 and wide["busy_workers"] == 75
    with pytest.raises(ValueError, match="at least one node"):
        project(figures, nodes=0, cpus=2)
