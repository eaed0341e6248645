"""A simulated run's CPMs sent as ETSI UPER and read by a second, separately compiled decoder
fuse to the JSON path's grid, except on cells next to an edge of that grid (the bound of
docs/etsi-cpm.md: ETSI's 1 cm / 0.1 degree quantization and the ego size a CPM does not carry
move box and FoV borders by less than one cell)."""

from __future__ import annotations

import asn1tools
import cv2
import numpy as np
import pytest
from helpers.etsi_asn1 import asn1_dir

from cp_bench.etsi import simulated_cpms
from cp_fusion_server.adapters import agent_input
from cp_fusion_server.core.pipeline import FusionCore
from cp_fusion_server.presets import paper_config
from cp_schemas import codec, models
from cp_schemas.etsi import asn1
from cp_schemas.etsi.codec import EtsiCodec
from cp_schemas.etsi.convert import GeoContext
from cp_schemas.geodesy import Origin
from cp_schemas.geometry import GridSpec

VALUE_SET = "TrafficParticipantType (unknown|passengerCar..tram|agricultural)"


def second_decoder(tmp_path) -> EtsiCodec:
    """asn1tools compiled again, from a text-patched copy of the modules, with named enums, and
    read by asn1tools itself (``fast=False``): shares no compiled state, none of
    ``cp_schemas.etsi.asn1``'s patching and none of the generated fast codec with the encoder."""
    files = []
    for p in sorted(asn1_dir().glob("*.asn")):
        text = p.read_text(encoding="latin-1")
        if VALUE_SET in text:
            text = text.replace(VALUE_SET, "TrafficParticipantType (0..14)")
        out = tmp_path / p.name
        out.write_text(text, encoding="latin-1")
        files.append(str(out))
    compiled = asn1tools.compile_files(files, "uper", encoding="latin-1", numeric_enums=False)
    value_sets = (asn1.ValueSet("ObjectClass.vehicleSubClass", frozenset({0, *range(5, 12), 14}), (0, 14)),)
    spec = asn1.Spec(compiled, tmp_path, value_sets)
    return EtsiCodec(spec, CTX, fast=False)


def _with(mgmt: dict, altitude: dict) -> dict:
    rp = mgmt["referencePosition"] | {"altitude": altitude}
    return mgmt | {"referencePosition": rp}


CTX = GeoContext(Origin(48.2656, 11.6707, 480.0), utc_offset_ns=1_797_163_200 * 10**9)


@pytest.fixture(scope="module")
def run_cpms():
    return simulated_cpms(8.0, seed=7)


def test_uper_cpms_fuse_to_the_json_grid_within_the_resolution_bound(run_cpms, tmp_path) -> None:
    encoder = EtsiCodec(asn1.load(asn1_dir()), CTX)
    decoder = second_decoder(tmp_path)
    spec = GridSpec.from_region(-120, -120, 120, 120, 0.5)
    json_core, uper_core = FusionCore(paper_config(grid=spec)), FusionCore(paper_config(grid=spec))
    by_time: dict[int, list[models.CPM]] = {}
    for m in run_cpms:
        by_time.setdefault(m.header.generation_time_ns, []).append(m)
    assert len(by_time) >= 70 and sum(len(m.objects) for m in run_cpms) > 100
    kernel = np.ones((3, 3), np.uint8)
    steps = 0
    last_sensors: dict[int, list[models.SensorInfo]] = {}
    last_json: dict[int, list[models.SensorInfo]] = {}
    for t_ns, cpms in sorted(by_time.items()):
        via_json = []
        for m in cpms:
            j = codec.decode(models.CPM, codec.encode(m))
            if j.sensors:  # the server's rule: a CPM without the container uses the sender's last one
                last_json[j.header.station_id] = j.sensors
            via_json.append(agent_input(j, last_json.get(j.header.station_id)))
        via_uper = []
        for m in cpms:
            data = encoder.encode(m)
            a, b = encoder.decode(data), decoder.decode(data)
            assert a.containers.keys() == b.containers.keys()
            alt_b = b.management["referencePosition"]["altitude"]
            assert alt_b["altitudeConfidence"] == "unavailable"  # named enums in this configuration
            assert a.management == _with(b.management, alt_b | {"altitudeConfidence": 15})
            assert a.containers[5] == b.containers[5]  # the two decoders agree field by field
            cpm, dropped = decoder.to_cpm(b, seq=m.header.seq, source=m.source)
            assert dropped == {} and len(cpm.objects) == len(m.objects)
            if cpm.sensors:  # the server's rule: a CPM without the container uses the sender's last one
                last_sensors[cpm.header.station_id] = cpm.sensors
            via_uper.append(agent_input(cpm, last_sensors.get(cpm.header.station_id)))
        pj = json_core.step(t_ns, via_json).probability
        pu = uper_core.step(t_ns, via_uper).probability
        edge = cv2.dilate(pj, kernel) != cv2.erode(pj, kernel)
        diff = np.abs(pj - pu) > 1e-6
        assert not (diff & ~edge).any(), f"t={t_ns}: cells differ away from any edge"
        assert diff.mean() < 0.005, f"t={t_ns}: {diff.mean():.2%} of cells differ"
        steps += 1
    assert steps == len(by_time)
    # the encoder wrote and read every CPM with the generated codec; the decoder used asn1tools only
    assert encoder.stats.fast_encoded == encoder.stats.fast_decoded == len(run_cpms)
    assert not encoder.stats.asn1tools_encoded and not encoder.stats.asn1tools_decoded
    assert decoder.stats.fast_decoded == 0 and sum(decoder.stats.asn1tools_decoded.values()) == len(run_cpms)
