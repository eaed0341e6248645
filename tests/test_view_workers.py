"""cp-fusion --workers: the agents' fields of view computed on worker processes are the views
one process computes, bit for bit, whatever the split; a caller may keep them while later steps
run; a worker that dies fails one step loudly and is replaced; a live server with workers
publishes grids that ``cp-log reproduce`` (one process) recomputes exactly."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT, console, free_port, wait_port
from helpers.reproduce import reproduced_bit_for_bit

from cp_bench.scenes import synthetic_scene
from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core import FusionCore, GridSpec
from cp_fusion_server.core.fov import Sensor, ViewRequest, compute_views
from cp_fusion_server.core.registration import RegistrationConfig
from cp_fusion_server.presets import paper_config
from cp_fusion_server.view_workers import ARRAY_FIELDS, ViewWorkerError, ViewWorkers

SPEC = GridSpec.from_region(0, 0, 60, 40, 0.2)


@pytest.fixture(scope="module")
def workers():
    w = ViewWorkers(2, min_agents=2)
    yield w
    w.close()


def _requests(seed: int) -> list[ViewRequest]:
    """Agents of a synthetic scene with a front radar beside their 360° sensor, one agent half
    off the grid and one wholly off it (an empty window), every one with its footprint."""
    rng = np.random.default_rng(seed)
    out = []
    for a in synthetic_scene(SPEC, 11, n_objects=12, sensor_range=18.0, seed=seed):
        sensors = [Sensor(2 * math.pi, 18.0), Sensor(math.radians(60), 30.0, 1.5, 0.2, 0.1)]
        out.append(
            ViewRequest(a.station_id, np.array([a.x, a.y, a.yaw]), sensors, a.objects[:, [0, 1, 4, 5, 6]], (4.5, 1.8))
        )
    out.append(ViewRequest(90, np.array([-3.0, 20.0, 0.3]), [Sensor(2 * math.pi, 10.0)], np.zeros((0, 5)), (4.5, 1.8)))
    out.append(ViewRequest(91, np.array([500.0, 500.0, 0.0]), [Sensor(2 * math.pi, 10.0)], np.zeros((0, 5)), None))
    static = rng.random(SPEC.shape) < 0.002
    return out, static


def _assert_same(got, want) -> None:
    assert [v.station_id for v in got] == [v.station_id for v in want]
    for g, w in zip(got, want):
        assert (g.r0, g.c0) == (w.r0, w.c0)
        for name in ARRAY_FIELDS:
            a, b = getattr(g, name), getattr(w, name)
            assert a.dtype == b.dtype and a.shape == b.shape, name
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_views_from_workers_are_the_views_of_one_process_and_stay_valid(workers):
    kept = []
    for seed in (1, 2, 3, 4):
        requests, static = _requests(seed)
        want = compute_views(SPEC, requests, 0.2, static, 1.0)
        assert sum(v.n_visible for v in want) > 10_000 and want[-1].labels.size == 0
        got = workers(SPEC, requests, 0.2, static, 1.0)
        _assert_same(got, want)
        assert not got[-2].labels.flags.writeable  # views in a worker's arena are read-only
        kept.append((got, want))
    for got, want in kept:  # later steps wrote other arenas: the views kept are untouched
        _assert_same(got, want)
    assert 0.05 <= workers.share <= 0.95


@pytest.mark.parametrize(
    "config",
    [
        ServerConfig().fusion_config().model_copy(update={"grid": SPEC, "seed": 4}),
        paper_config(grid=SPEC, seed=4, registration=RegistrationConfig(), tracking_mode="predict"),
    ],
    ids=["live-defaults", "registration-predict"],
)
def test_a_core_with_workers_gives_the_same_steps(workers, config):
    plain, split = FusionCore(config), FusionCore(config, views_fn=workers)
    for t in range(3):
        agents = synthetic_scene(SPEC, 10, n_objects=15, sensor_range=20.0, seed=t, t_ns=t * 100_000_000, noise=0.3)
        a, b = plain.step(t * 100_000_000, agents), split.step(t * 100_000_000, agents)
        np.testing.assert_array_equal(a.probability, b.probability)
        np.testing.assert_array_equal(a.uncertain, b.uncertain)
        assert [r.describe() for r in a.reports] == [r.describe() for r in b.reports]
        _assert_same(b.views, a.views)


def test_a_killed_worker_fails_one_step_loudly_and_is_replaced(workers):
    requests, static = _requests(7)
    want = compute_views(SPEC, requests, 0.0, static, 1.0)
    _assert_same(workers(SPEC, requests, 0.0, static, 1.0), want)
    victim = workers._workers[1].proc
    os.kill(victim.pid, signal.SIGKILL)
    victim.join(5)
    with pytest.raises(ViewWorkerError, match="lost"):
        workers(SPEC, requests, 0.0, static, 1.0)
    assert workers._workers[1].proc.pid != victim.pid
    _assert_same(workers(SPEC, requests, 0.0, static, 1.0), want)


def test_a_worker_lost_before_its_chunk_is_sent_leaves_no_reply_of_the_others_behind(workers):
    """Worker 1 is dead when the step sends it its chunk: worker 0 was sent its own, so its
    reply must be read in that step, or the next step would take it for the answer to other
    requests."""
    requests, static = _requests(9)
    _assert_same(workers(SPEC, requests, 0.0, static, 1.0), compute_views(SPEC, requests, 0.0, static, 1.0))
    victim = workers._workers[1].proc
    os.kill(victim.pid, signal.SIGKILL)
    victim.join(5)
    with pytest.raises(ViewWorkerError, match="lost"):
        workers(SPEC, requests, 0.0, static, 1.0)
    other, static2 = _requests(10)
    _assert_same(workers(SPEC, other, 0.0, static2, 1.0), compute_views(SPEC, other, 0.0, static2, 1.0))


def test_a_request_that_fails_in_a_worker_names_the_error_and_leaves_no_reply_behind(workers):
    requests, static = _requests(8)
    last = requests[-1]  # the last request is always in a worker's chunk (this process's comes first)
    bad = requests[:-1] + [ViewRequest(last.station_id, last.pose, [Sensor(2 * math.pi, 1e9)], last.objects, None)]
    with pytest.raises(ViewWorkerError, match="sensor range too long"):
        workers(SPEC, bad, 0.0, static, 1.0)
    _assert_same(workers(SPEC, requests, 0.0, static, 1.0), compute_views(SPEC, requests, 0.0, static, 1.0))


def test_live_server_with_workers_is_reproduced_bit_for_bit_by_one_process(procs, tmp_path):
    """cp-fusion --workers 1 fuses 14 agents (the view workers take part at 8 and more); every
    recorded grid is what ``cp-log reproduce`` computes in one process from the recorded CPMs."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs.start(console("cp-router"), "--listen", ep, name="router")
    wait_port(port)
    common = ["--scenario", "e2e", "--connect", ep, "--mode", "client"]
    log = tmp_path / "run.mcap"
    rec = procs.start(console("cp-record"), *common, "--out", str(log), name="record")
    grid = ["--center", "50,50", "--grid-size", "200", "--resolution", "0.5", "--clock", "wall"]
    fusion = procs.start(console("cp-fusion"), *common, *grid, "--workers", "1", "--seed", "2", name="fusion")
    time.sleep(2.0)
    agents = subprocess.run(
        [
            sys.executable,
            "-m",
            "cp_bench.e2e_agents",
            ep,
            "1",
            "14",
            "10",
            "4",
            json.dumps([0, 0, 100, 100]),
            "3",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert agents.returncode == 0, agents.stderr
    assert json.loads(agents.stdout)["sent"] == 14 * 40
    time.sleep(1.0)
    for p in (fusion, rec):
        p.terminate()
        p.wait(timeout=20)
    log_text = procs.output(fusion)
    assert "ViewWorkerError" not in log_text and "step failed" not in log_text, log_text[-2000:]
    split = [int(w.split("=")[1]) for w in log_text.split() if w.startswith("split_steps=")]
    assert split and split[-1] > 20, log_text[-2000:]  # the workers took part in the steps
    reproduced_bit_for_bit(log, more_than=20)
