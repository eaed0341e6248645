"""The OBU bridge as a process: UPER datagrams on UDP -> cp-etsi-bridge -> bus -> cp-fusion grid;
virtual cp-agents -> cp-etsi-bridge -> UDP datagrams that decode as ETSI CPMs, all <= 1398 B."""

from __future__ import annotations

import re
import socket
import time
from pathlib import Path

import asn1tools
import numpy as np
from conftest import console, free_port
from helpers.etsi_asn1 import asn1_dir

from cp_schemas import grids, keys, map_service, mapframe, models
from cp_schemas.bus import Bus, BusConfig
from cp_schemas.etsi import asn1
from cp_schemas.etsi.codec import EtsiCodec
from cp_schemas.etsi.convert import GeoContext
from cp_schemas.geodesy import Origin

SCEN = "obu"
ORIGIN = "48.2656,11.6707,480"
OBU_STATION = 900


def _wait_for(procs, proc, text: str, timeout: float = 30.0) -> None:
    """Until the process has logged ``text`` (it is ready), so no early datagram is lost."""
    procs.wait_output(proc, text, timeout)
    time.sleep(0.3)


def _obu_cpm(t_ns: int, n_objects: int, ego_x: float = 0.0) -> models.CPM:
    """What a real vehicle's OBU would receive: ego near the origin, a car 12 m east of it."""
    objs = [models.PerceivedObject(object_id=1, x=ego_x + 12.0, y=0.0, length=4.5, width=1.8, x_std=0.1, y_std=0.1)]
    objs += [
        models.PerceivedObject(
            object_id=10 + k,
            x=ego_x - 30.0 + (k % 10) * 3.0,
            y=-40.0 + (k // 10) * 3.0,
            length=0.6,
            width=0.6,
            classification=models.ObjectClass.PEDESTRIAN,
        )
        for k in range(n_objects - 1)
    ]
    return models.CPM(
        header=models.Header(station_id=OBU_STATION, generation_time_ns=t_ns, seq=0),
        originating_vehicle=models.OriginatingVehicle(x=ego_x, y=0.0, x_std=0.05, y_std=0.05),
        sensors=[models.SensorInfo(fov_deg=360.0, range_m=50.0)],
        objects=objs,
    )


def test_uper_from_the_obu_reaches_the_fused_grid(router: str, procs, tmp_path: Path) -> None:
    port = free_port()
    common = ["--scenario", SCEN, "--connect", router, "--mode", "client"]
    bridge = procs.start(
        console("cp-etsi-bridge"),
        *common,
        "--asn1-dir",
        str(asn1_dir()),
        "--origin",
        ORIGIN,
        "--obu-listen",
        str(port),
        "--status-every",
        "1",
        name="bridge",
    )
    procs.start(
        console("cp-fusion"),
        *common,
        "--grid-size",
        "200",
        "--resolution",
        "0.5",
        "--clock",
        "wall",
        "--max-age-ms",
        "2000",
        name="fusion",
    )
    etsi = EtsiCodec(asn1.load(asn1_dir()), GeoContext(Origin.parse(ORIGIN), utc_offset_ns=0))
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        grid_in = bus.subscribe(keys.grid(SCEN), maxsize=1000)
        cpm_in = bus.subscribe(keys.cpm(SCEN, OBU_STATION), maxsize=1000)
        _wait_for(procs, bridge, "bridging obu")
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent_segmented = 0
        deadline = time.monotonic() + 40
        grids_seen: list[models.FusedGrid] = []
        cpms: list[models.CPM] = []
        i = 0

        def fused() -> int:
            return len([g for g in grids_seen if OBU_STATION in g.header.agents])

        while time.monotonic() < deadline and (i < 12 or fused() < 5):
            datagrams, deferred = etsi.encode_segments(
                _obu_cpm(time.time_ns(), 120 if i % 3 == 0 else 4, ego_x=0.1 * i)
            )
            assert deferred == [] and all(len(d) <= 1398 for d in datagrams)
            sent_segmented += int(len(datagrams) > 1)
            for d in reversed(datagrams):  # segments may arrive in any order
                udp.sendto(d, ("127.0.0.1", port))
            udp.sendto(b"\x02\x0e" + b"\xff" * 30, ("127.0.0.1", port))  # hostile: counted, bridge keeps going
            i += 1
            time.sleep(0.1)
            grids_seen += [r.msg for r in grid_in.drain() if r.ok]
            cpms += [r.msg for r in cpm_in.drain() if r.ok]
        assert bridge.poll() is None, procs.output(bridge)
    assert sent_segmented >= 3
    assert cpms and all(c.source == models.SourceKind.REAL for c in cpms)
    assert [c.header.seq for c in cpms] == list(range(len(cpms)))
    assert {len(c.objects) for c in cpms} == {4, 120}  # segments joined into one CPM again
    fused = [g for g in grids_seen if OBU_STATION in g.header.agents]
    assert len(fused) >= 5, procs.output(bridge)[-3000:]
    g = fused[-1].grid
    p = grids.array_from_grid(g, "occupancy")
    x0, y0, res = g.pose.position.x, g.pose.position.y, g.cell_size.x
    car = p[int((0.0 - y0) / res), int((cpms[-1].objects[0].x - x0) / res)]
    free = p[int((0.0 - y0) / res), int((cpms[-1].originating_vehicle.x + 6.0 - x0) / res)]
    assert car > 0.6 and free < 0.4, (car, free)
    time.sleep(1.5)
    out = procs.output(bridge)
    assert "rejected [malformed_uper]" in out and re.search(r"rejected=\{'malformed_uper': \d+", out)
    # every good datagram read by the generated codec; hostile ones rejected, not counted as decoded
    assert re.search(
        r"UPER codec: fast_encoded=0 fast_decoded=[1-9]\d* asn1tools_encoded=\{\} asn1tools_decoded=\{\}", out
    )


def _independent_decoder(tmp_path: Path):
    files = []
    for p in sorted(asn1_dir().glob("*.asn")):
        text = p.read_text(encoding="latin-1").replace(
            "TrafficParticipantType (unknown|passengerCar..tram|agricultural)", "TrafficParticipantType (0..14)"
        )
        (tmp_path / p.name).write_text(text, encoding="latin-1")
        files.append(str(tmp_path / p.name))
    return asn1tools.compile_files(files, "uper", encoding="latin-1")


def _crowd_trace(path: Path, station: int, n_objects: int, seconds: float) -> None:
    with path.open("w") as fh:
        for k in range(int(seconds * 10)):
            t = k * 100_000_000
            objs = [
                models.PerceivedObject(
                    object_id=j, x=20.0 + (j % 15) * 2.5 + 0.5 * k, y=-20.0 + (j // 15) * 2.5, vx=5.0, yaw=0.0
                )
                for j in range(n_objects)
            ]
            v = models.AgentView(
                station_id=station, time_ns=t, ego=models.OriginatingVehicle(x=0.5 * k, y=0.0, vx=5.0), objects=objs
            )
            fh.write(v.model_dump_json() + "\n")


def test_virtual_agents_go_out_as_etsi_datagrams_within_1398_bytes(router: str, procs, tmp_path: Path) -> None:
    common = ["--scenario", SCEN, "--connect", router, "--mode", "client"]
    obu = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    obu.bind(("127.0.0.1", 0))
    obu.settimeout(0.2)
    with Bus(BusConfig(mode="client", connect=[router])) as bus:
        frame = mapframe.MapFrame(
            scenario=SCEN,
            origin=mapframe.parse_origin(ORIGIN),
            origin_source="cli",
            utc_offset_ns=1_797_163_200 * 10**9,
        )
        service = map_service.MapFrameService(bus, frame)  # the bridge finds the origin on cp/<s>/map
        bridge = procs.start(
            console("cp-etsi-bridge"),
            *common,
            "--asn1-dir",
            str(asn1_dir()),
            "--obu-send",
            f"127.0.0.1:{obu.getsockname()[1]}",
            "--max-segments",
            "2",
            "--status-every",
            "1",
            name="bridge",
        )
        _wait_for(procs, bridge, "bridging obu")  # it has the origin from cp/<s>/map and listens
        for sid, n in ((1, 3), (2, 60), (3, 150)):
            trace = tmp_path / f"v{sid}.ndjson"
            _crowd_trace(trace, sid, n, 4.0)
            procs.start(
                console("cp-agent"),
                *common,
                "--station-id",
                str(sid),
                "--source",
                "replay-file",
                str(trace),
                "--keep-stamps",
                name=f"agent{sid}",
            )
        datagrams: list[bytes] = []
        deadline = time.monotonic() + 25
        while time.monotonic() < deadline:
            try:
                datagrams.append(obu.recv(65535))
            except TimeoutError:
                if len(datagrams) > 60 and time.monotonic() > deadline - 15:
                    break
        time.sleep(1.5)
        service.close()
    out = procs.output(bridge)
    assert bridge.poll() is None, out
    assert datagrams and max(len(d) for d in datagrams) <= 1398
    decoder = _independent_decoder(tmp_path)
    by_station: dict[int, list[dict]] = {}
    for d in datagrams:
        msg = decoder.decode("CollectivePerceptionMessage", d, check_constraints=True)
        assert msg["header"] == {"protocolVersion": 2, "messageId": 14, "stationId": msg["header"]["stationId"]}
        by_station.setdefault(msg["header"]["stationId"], []).append(msg)
    assert set(by_station) == {1, 2, 3}
    seg3 = [m["payload"]["managementContainer"].get("segmentationInfo") for m in by_station[3]]
    assert {"thisMsgNo": 2, "totalMsgNo": 2} in seg3  # 150 objects: segmented ...
    counts = [int(x) for x in re.findall(r"deferred_objects=(\d+)", out)]
    assert counts and max(counts) > 0  # ... and what two segments cannot hold is deferred, counted
    ref = by_station[1][0]["payload"]["managementContainer"]["referencePosition"]
    x, y = Origin.parse(ORIGIN).to_local(ref["latitude"] * 1e-7, ref["longitude"] * 1e-7)
    assert abs(y) < 0.01 and abs(x / 0.5 - round(x / 0.5)) < 0.03  # the ego at (0.5 k, 0) of the trace
    per_cpm: dict[int, int] = {}  # station 2's objects per CPM (segments share the reference time)
    for m in by_station[2]:
        t = m["payload"]["managementContainer"]["referenceTime"]
        per_cpm[t] = per_cpm.get(t, 0) + len(asn1_inner(decoder, m))
    counts_2 = [per_cpm[t] for t in sorted(per_cpm)]
    assert counts_2[0] == 60 and np.mean(counts_2) < 60  # inclusion rules: unchanged objects wait


def asn1_inner(decoder, msg: dict) -> list:
    for w in msg["payload"]["cpmContainers"]:
        if w["containerId"] == 5:
            return decoder.decode("PerceivedObjectContainer", w["containerData"])["perceivedObjects"]
    return []
