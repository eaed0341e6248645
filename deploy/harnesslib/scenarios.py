"""The harness scenarios, as data: each a function ``scn_x(h) -> detail`` (raise Fail or Pending)
and a ``Scenario`` entry in ``SCENARIOS`` naming the console scripts it needs."""

from __future__ import annotations

import re
import time

from .base import AGENTS, ENTRY_POINTS, SCENARIO, Fail, Scenario, median, run, wait_for
from .build import Harness
from .secure import scn_secure
from .sharded import scn_sharded
from .stack import ALL, stop_recorder_and_read, topic_count


def scn_image_smoke(h: Harness) -> str:
    """The image starts, every entry point answers --help, the native pieces load."""
    checks = {
        "imports": [
            "python",
            "-c",
            "import libsumo, zenoh, cv2, numpy, mcap, pydantic, sumolib, json5; "
            "print('libsumo', libsumo.__file__ is not None, 'zenoh', zenoh.__version__ if hasattr(zenoh,'__version__') else '?')",
        ],
        "sumo --version": ["sumo", "--version"],
        "tc (iproute2)": ["tc", "-V"],
        "project": ["python", "-c", "import cp_schemas, cp_agent, cp_fusion_server, sim_bridge"],
        "scenario files": [
            "sh",
            "-c",
            f"test -d /opt/cp-hybrid/scenarios/{SCENARIO} && ls /opt/cp-hybrid/scenarios/{SCENARIO}",
        ],
    }
    bad, ok = [], []
    for name, cmd in checks.items():
        p = h.docker_run(*cmd)
        (ok if p.returncode == 0 else bad).append(
            name if p.returncode == 0 else f"{name}: {(p.stderr or p.stdout).strip()[-300:]}"
        )
    pending = []
    for ep in ENTRY_POINTS:
        if h.ready.get(ep) != "":
            pending.append(f"{ep} ({h.ready.get(ep)})")
            continue
        p = h.docker_run(ep, "--help")
        if p.returncode == 0 and "usage" in p.stdout.lower():
            ok.append(f"{ep} --help")
        else:
            bad.append(f"{ep} --help: rc {p.returncode} {(p.stderr or p.stdout).strip()[-300:]}")
    size = run(["docker", "image", "inspect", "-f", "{{.Size}}", h.image], quiet=True).stdout.strip()
    if bad:
        raise Fail("; ".join(bad))
    detail = f"{len(ok)} checks ok, image {int(size) / 1e6:.0f} MB"
    if pending:
        detail += f"; entry points not importable yet: {', '.join(pending)}"
        if h.args.strict:
            raise Fail(detail)
    return detail


def scn_e2e(h: Harness) -> str:
    """Fused grids arrive from every agent, and the fused coverage is above ego-only."""
    s = h.stack("e2e")
    s.up("router", "sim", "fusion", "recorder", "agent1")
    probe = h.probe(s)
    try:
        t_first = h.wait_grids(s, probe, {1}, timeout=120)
        t = probe.collect(8)
        ego = [r.fov_coverage for r in probe.reports_since(t) if set(r.header.agents) == {1}]
        if not ego:
            raise Fail("no reliability report with agent 1 alone")
        s.up(*[f"agent{i}" for i in AGENTS[1:]])
        t_all = h.wait_grids(s, probe, set(AGENTS), timeout=90)
        t = probe.collect(8)
        full = [r.fov_coverage for r in probe.reports_since(t) if set(AGENTS) <= set(r.header.agents)]
        if not full:
            raise Fail("no reliability report listing all six agents")
        if not median(full) > median(ego):
            raise Fail(f"fused coverage {median(full):.3f} is not above ego-only {median(ego):.3f}")
        topics = stop_recorder_and_read(h, s)
        missing = [i for i in AGENTS if topic_count(topics, "cpm", i) == 0]
        if missing or topic_count(topics, "grid") == 0:
            raise Fail(f"recording lacks cpm from {missing} or grids; topics: {sorted(topics)[:20]}")
        return (
            f"first grid {t_first:.1f} s, all six {t_all:.1f} s; coverage ego-only {median(ego):.3f} -> "
            f"fused {median(full):.3f}; mcap {sum(t['count'] for t in topics.values())} msgs, "
            f"{topic_count(topics, 'grid')} grids"
        )
    finally:
        probe.close()


def netem_available(h: Harness) -> bool:
    p = h.docker_run(
        "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms", extra=["--cap-add", "NET_ADMIN"]
    )
    return p.returncode == 0


def scn_netem_delay(h: Harness) -> str:
    """+200 ms on agent1's link: its CPM age at the fusion server rises by that much. Grids carry
    the run clock (--fusion-stamp now): under sim-step an age is whole simulator steps, +200 or
    +300 ms by the phase of the fusion's timer against the simulator's."""
    added = 200.0
    use_netem = netem_available(h)
    env = {"CP_FUSION_ARGS": "--fusion-stamp now", **({} if use_netem else {"AGENT1_CONNECT": "tcp/link1:7447"})}
    s = h.stack("delay", env=env)
    s.up("router", *(["link1"] if not use_netem else []), "sim", "fusion", *[f"agent{i}" for i in AGENTS])
    probe = h.probe(s)
    try:
        h.wait_grids(s, probe, set(AGENTS), timeout=150)

        def ages(t: float) -> dict[int, float]:
            per: dict[int, list[float]] = {}
            for r in probe.reports_since(t):
                for a in r.agents:
                    per.setdefault(a.station_id, []).append(a.age_ms)
            return {k: median(v) for k, v in per.items()}

        stale0 = max((r.inputs.stale for r in probe.reports_since(0)), default=0)
        before = ages(probe.collect(10))

        def set_delay(ms: float) -> None:
            if use_netem:
                s.exec("agent1", "tc", "qdisc", "replace", "dev", "eth0", "root", "netem", "delay", f"{ms:.0f}ms")
            else:
                s.exec("link1", "sh", "-c", f"echo {ms:.0f} > /tmp/delay_ms")

        set_delay(added)
        time.sleep(3)
        after = ages(probe.collect(10))
        stale1 = max((r.inputs.stale for r in probe.reports_since(0)), default=0)
        if 1 not in before or 1 not in after:
            raise Fail(f"no age readings for agent 1 (before {before}, after {after})")
        rise = after[1] - before[1]
        others = [after[i] - before[i] for i in AGENTS[1:] if i in before and i in after]
        how = "tc netem" if use_netem else "delay forwarder (no sch_netem in this kernel)"
        detail = (
            f"{how}: agent1 age {before[1]:.0f} -> {after[1]:.0f} ms (+{rise:.0f}), others "
            f"{median(others):+.0f} ms; stale count {stale0} -> {stale1}"
        )
        if not (added - 60 <= rise <= added + 80):
            raise Fail(f"agent1's age rose by {rise:.0f} ms, expected {added:.0f} ms ± 60/80; {detail}")
        if others and abs(median(others)) > 50:
            raise Fail(f"the other agents' age moved too: {detail}")
        # Stale-data handling (cp-fusion --max-age-ms, default 500: "CPMs older than this are
        # stale" and are left out of the fusion step). +200 ms stays under it; push agent1 past
        # it and back, and check that it drops out of the fused inputs and returns.
        max_age = 500.0
        set_delay(max_age + 300)
        time.sleep(2)
        t = probe.collect(5)
        grids = probe.grids_since(t)
        ages1 = [a.age_ms for r in probe.reports_since(t) for a in r.agents if a.station_id == 1]
        pattern = "".join("1" if 1 in a else "." for a in grids)
        with1 = sum(1 for a in grids if 1 in a)
        others_in = sum(1 for a in grids if set(AGENTS[1:]) <= set(a))
        stale2 = max((r.inputs.stale for r in probe.reports_since(t)), default=0)
        set_delay(0)
        t = time.monotonic()
        _, dt_back = wait_for("agent1 back in the fused inputs", lambda: any(1 in a for a in probe.grids_since(t)), 15)
        detail += (
            f"; at +{max_age + 300:.0f} ms (> max age {max_age:.0f}) agent1 in {with1}/{len(grids)} "
            f"grids (others in {others_in}), stale count {stale2}; back {dt_back:.1f} s after the delay went"
        )
        if with1 > 0.2 * len(grids):
            detail += (
                f"\n  agent1 in grid (1) or not (.) over time: {pattern}\n  agent1 age_ms in reports: "
                f"{[round(x) for x in ages1][:60]}"
            )
        if not grids or with1 > 0.2 * len(grids) or stale2 <= stale1:
            raise Fail(f"stale CPMs of agent1 were not left out as documented: {detail}")
        return detail
    finally:
        probe.close()


def scn_agent_loss(h: Harness) -> str:
    """Kill agent3, cut agent4 off the network: each noticed, grids continue, both rejoin."""
    s = h.stack("loss")
    s.up(*ALL)
    probe = h.probe(s)
    bound = 5.0  # stated bound: lease 1 s + a fusion step or two

    def gone(station: int, t: float):
        return any(
            station in r.inputs.agents_gone and station not in r.inputs.agents_alive for r in probe.reports_since(t)
        )

    def back(station: int, t: float):
        """Fused again (in a grid's header) and reported alive again, both after t."""
        return any(station in set(a) for a in probe.grids_since(t)) and any(
            station in r.inputs.agents_alive and station not in r.inputs.agents_gone for r in probe.reports_since(t)
        )

    try:
        h.wait_grids(s, probe, set(AGENTS), timeout=150)
        out = []
        t = time.monotonic()
        run(["docker", "kill", s.cid("agent3")])
        _, dt = wait_for("the server to report agent 3 gone", lambda: gone(3, t), bound)
        live = probe.agent_alive(3)
        out.append(f"kill agent3: reported gone in {dt:.1f} s (liveliness {'dropped' if live is False else live})")
        t = time.monotonic()
        run(["docker", "network", "disconnect", s.net("edge"), s.cid("agent4")])
        _, dt = wait_for("the server to report agent 4 gone", lambda: gone(4, t), bound + 2)
        out.append(f"cut agent4: gone in {dt:.1f} s")
        t = time.monotonic()
        _, _ = wait_for("grids to keep coming", lambda: len(probe.grids_since(t)) >= 3, 10)
        t = time.monotonic()
        run(["docker", "network", "connect", s.net("edge"), s.cid("agent4")])
        s.compose("start", "agent3")
        _, dt = wait_for("agents 3 and 4 back in the fused grid", lambda: back(3, t) and back(4, t), 60)
        out.append(f"both rejoined in {dt:.1f} s")
        return "; ".join(out)
    finally:
        probe.close()


def scn_router_restart(h: Harness) -> str:
    """Restart the router mid-run: every client reconnects, grids resume within the bound, the
    recorder's file stays readable."""
    bound = 20.0
    s = h.stack("restart")
    s.up(*ALL)
    probe = h.probe(s)
    try:
        h.wait_grids(s, probe, set(AGENTS), timeout=150)
        probe.collect(3)
        t_down = time.monotonic()
        s.compose("restart", "-t", "2", "router")
        t_up, t_up_wall_ns = time.monotonic(), time.time_ns()
        # The probe reconnects by address; a restarted container normally keeps it, but re-read.
        ip = s.ip("router", "core")
        if f"tcp/{ip}:7447" != probe.endpoint:
            probe.close()
            probe = h.probe(s)
        wait_for("grids after the restart", lambda: len(probe.grids_since(t_up)) > 0, bound)
        h.wait_grids(s, probe, set(AGENTS), timeout=bound, since=t_up)
        probe.collect(3)
        after_up = [(x, a) for x, a in probe.grid_log if x >= t_up]
        dt_any = after_up[0][0] - t_up
        dt_all = next(x for x, a in after_up if set(AGENTS) <= set(a)) - t_up
        # The longest silence in fused grids around the restart, as the host saw it.
        ts = [x for x, _ in probe.grid_log if x >= t_down - 5]
        gap = max((b - a for a, b in zip(ts, ts[1:])), default=float("nan"))
        topics = stop_recorder_and_read(h, s, after_ns=t_up_wall_ns)
        grids_after = sum(tt["after"] for n, tt in topics.items() if re.search(r"/grid/", n))
        if not grids_after:
            summary = {
                n: (tt["count"], tt["after"], round((tt["last_ns"] - t_up_wall_ns) / 1e9, 1))
                for n, tt in sorted(topics.items())[:12]
            }
            raise Fail(
                "the recording holds no grid after the restart (the recorder did not get data "
                f"again?); topic: (count, after restart, last - restart s) {summary}\n"
                + s.dump_logs(["recorder", "router"])
            )
        if not gap < bound:
            raise Fail(f"grids stopped for {gap:.1f} s (bound {bound:.0f} s)")
        return (
            f"router restart took {t_up - t_down:.1f} s; grids back {dt_any:.1f} s after it was up, "
            f"from all six agents {dt_all:.1f} s; longest grid gap {gap:.1f} s (bound {bound:.0f} s); "
            f"recording readable, {topic_count(topics, 'grid')} grids, {grids_after} after the restart"
        )
    finally:
        probe.close()


def scn_two_routers(h: Harness) -> str:
    """Agents behind router A, fusion and recorder behind router B (B connects to A)."""
    s = h.stack("tworouters", extra_files=["compose.two-routers.yaml"])
    s.up("router", "router-b")
    # Compose merged `router` onto core too; take it off so fusion's data must cross B<->A.
    run(["docker", "network", "disconnect", s.net("core"), s.cid("router")])
    s.up(*ALL)
    probe_b = h.probe(s, "router-b", "core")
    probe_a = h.probe(s, "router", "edge")
    try:
        dt = h.wait_grids(s, probe_b, set(AGENTS), timeout=150, services=["fusion", "router-b", "router"])
        dt_a = h.wait_grids(s, probe_a, set(AGENTS), timeout=20, services=["fusion", "router-b", "router"])
        topics = stop_recorder_and_read(h, s)
        missing = [i for i in AGENTS if topic_count(topics, "cpm", i) == 0]
        if missing:
            raise Fail(f"recorder behind B lacks cpm from agents {missing}")
        return (
            f"grids with all six agents behind B after {dt:.1f} s, and back behind A after {dt_a:.1f} s more; "
            f"recorder behind B saw every agent"
        )
    finally:
        probe_a.close()
        probe_b.close()


SCENARIOS: list[Scenario] = [
    Scenario(
        "image-smoke", scn_image_smoke, [], "image starts; libsumo/zenoh/cv2/numpy/mcap/pydantic, sumo, tc; --help"
    ),
    Scenario("e2e", scn_e2e, ENTRY_POINTS, "fused grids from every agent, coverage above ego-only, MCAP"),
    Scenario(
        "netem-delay",
        scn_netem_delay,
        ["cp-router", "cp-sim", "cp-agent", "cp-fusion"],
        "+200 ms on agent1: CPM age at fusion rises by that",
    ),
    Scenario("agent-loss", scn_agent_loss, ENTRY_POINTS, "kill one agent, cut another off; noticed, rejoin"),
    Scenario(
        "router-restart",
        scn_router_restart,
        ENTRY_POINTS,
        "router restarted: clients reconnect, grids resume, MCAP readable",
    ),
    Scenario("two-routers", scn_two_routers, ENTRY_POINTS, "agents behind A, fusion behind B, grids flow"),
    Scenario(
        "sharded",
        scn_sharded,
        ENTRY_POINTS,
        "two fusion shards behind two routers: each hears only the zones near its tile; stitched = one server",
    ),
    Scenario(
        "secure",
        scn_secure,
        ENTRY_POINTS,
        "mTLS + access control: honest run fused; no certificate, another's key, gossip, fusion's listener, "
        "another's token, forged grids: every door refused",
    ),
]
