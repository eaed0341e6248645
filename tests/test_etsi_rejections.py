"""Every rejection of cp-etsi-bridge names the field, as everywhere in the project: a real bridge
process, real UPER datagrams on loopback UDP, the counts of its status line."""

from __future__ import annotations

import re
import socket
import time

from conftest import console, free_port
from helpers.etsi_asn1 import asn1_dir

from cp_schemas import keys, models
from cp_schemas.etsi import asn1
from cp_schemas.etsi.codec import EtsiCodec
from cp_schemas.etsi.convert import GeoContext
from cp_schemas.geodesy import Origin

SCEN = "obu-rej"
ORIGIN = "48.2656,11.6707,480"
FAR = "58.2656,11.6707,480"  # 10 degrees north: about 1,110 km from the bridge's origin


def _cpm(t_ns: int, station: int) -> models.CPM:
    return models.CPM(
        header=models.Header(station_id=station, generation_time_ns=t_ns, seq=0),
        originating_vehicle=models.OriginatingVehicle(x=0.0, y=0.0),
        objects=[models.PerceivedObject(object_id=1, x=12.0, y=0.0)],
    )


def test_every_rejection_label_names_the_field(router, procs):
    port = free_port()
    bridge = procs.start(
        console("cp-etsi-bridge"),
        *("--scenario", SCEN, "--connect", router, "--mode", "client", "--asn1-dir", str(asn1_dir())),
        *("--origin", ORIGIN, "--obu-listen", str(port), "--status-every", "0.5"),
        name="bridge",
    )
    procs.wait_output(bridge, "bridging obu-rej", timeout=60)
    spec = asn1.load(asn1_dir())
    here = EtsiCodec(spec, GeoContext(Origin.parse(ORIGIN), utc_offset_ns=0))
    far = EtsiCodec(spec, GeoContext(Origin.parse(FAR), utc_offset_ns=0))
    now = time.time_ns()
    good = here.encode_segments(_cpm(now, 901))[0][0]
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for d in (
        b"\xff" * 40,  # not an ITS CPM header
        good,
        good,  # the same reference time again
        far.encode_segments(_cpm(now, 902))[0][0],  # valid ETSI, but 1,110 km north of the map frame
    ):
        udp.sendto(d, ("127.0.0.1", port))
    want = {
        "not_cpm_v2:header.messageId": 1,
        "duplicate_time:managementContainer.referenceTime": 1,
        "out_of_range:originating_vehicle.y": 1,
    }
    out = procs.wait_output(bridge, lambda o: f"rejected={want}" in o, timeout=30)
    for label in want:
        assert re.search(rf"ETSI datagram rejected \[{re.escape(label)}\] from 127\.0\.0\.1:\d+: ", out), label
    assert "received=4 published=1 " in out
    assert bridge.poll() is None


def test_a_cpm_etsi_cannot_carry_is_counted_by_its_field_on_the_way_out(router, bus, procs):
    obu = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    obu.bind(("127.0.0.1", 0))
    obu.settimeout(0.2)
    bridge = procs.start(
        console("cp-etsi-bridge"),
        *("--scenario", SCEN, "--connect", router, "--mode", "client", "--asn1-dir", str(asn1_dir())),
        *("--origin", ORIGIN, "--obu-send", f"127.0.0.1:{obu.getsockname()[1]}", "--status-every", "0.5"),
        "--no-etsi-rules",  # every CPM whole: its sensor container too
        name="bridge",
    )
    procs.wait_output(bridge, "bridging obu-rej", timeout=60)
    deadline, heard = time.monotonic() + 30, False
    while not heard:  # good CPMs until the first datagram: the bridge's subscription is in place
        assert time.monotonic() < deadline, procs.output(bridge)[-3000:]
        bus.publish(keys.cpm(SCEN, 5), _cpm(time.time_ns(), 5))
        try:
            heard = bool(obu.recv(2048))
        except TimeoutError:
            pass
    far_sensor = _cpm(time.time_ns(), 5).model_copy(update={"sensors": [models.SensorInfo(range_m=600.0)]})
    bus.publish(keys.cpm(SCEN, 5), far_sensor)  # ETSI's sensor range ends at 409.5 m
    out = procs.wait_output(bridge, lambda o: "rejected={'unrepresentable:sensors.range_m': 1}" in o, timeout=30)
    assert "not sendable as ETSI [unrepresentable:sensors.range_m]" in out
    assert bridge.poll() is None
