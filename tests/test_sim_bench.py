"""The simulation benchmark runs (tiny sizes) and reports sane figures."""

from cp_bench.sim import sim_benchmark


def test_sim_benchmark_small():
    rows = sim_benchmark(sizes=(6, 12), steps=5, verbose=False)
    assert [r["connected"] for r in rows] == [6, 12]
    for r in rows:
        assert r["connected_mean"] == r["connected"]
        assert r["sumo_steps_per_s"] > r["sensor_steps_per_s"] >= r["wire_steps_per_s"] > 0
