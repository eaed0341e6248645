"""Coordinates below zero as plain flag values: ``--tile -100,-100,0,100`` (not only
``--tile=-100,...``), ``--center -50,20``, cp-sim's ``--region``: argparse alone reads such a
value as an unknown option ("expected one argument")."""

from __future__ import annotations

import subprocess

import pytest
from conftest import console

from cp_schemas import cli


def test_a_real_shard_owns_a_tile_given_with_negative_coordinates(router, procs):
    """The west half of the shipped roundabout, as docs/scale-out.md writes it: the server
    starts and logs the tile grown by the overlap."""
    fusion = procs.start(
        console("cp-fusion"),
        "--connect",
        router,
        "--mode",
        "client",
        "--region",
        "west",
        "--tile",
        "-100,-100,0,100",
        "--overlap-m",
        "52",
        "--zone-m",
        "50",
        "--duration",
        "1",
        name="west",
    )
    out = procs.wait_output(fusion, "region west:", timeout=60)
    assert fusion.wait(timeout=60) == 0, procs.output(fusion)
    assert "408x608 cells of 0.50 m, x -152.0..52.0 y -152.0..152.0" in out, out


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (
            ["cp-fusion", "--tile", "-100,-100,-200,100"],
            "cp-fusion: region.tile (--region.tile): Value error, empty or infinite tile",
        ),
        (
            ["cp-fusion", "--center", "-50"],
            "cp-fusion: region.center (--region.center): Value error, must be X,Y, got '-50'",
        ),
        (
            ["cp-fusion", "--tile", "-1e3,5", "--grid-size", "-3"],
            "region.tile (--region.tile): Value error, a tile is XMIN",
        ),
    ],
)
def test_a_negative_value_reaches_the_checks_of_its_flag(argv, text):
    """A bad negative value is judged by its own flag's check, never "expected one argument"."""
    res = subprocess.run([console(argv[0]), *argv[1:]], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert text in res.stderr and "expected one argument" not in res.stderr, res.stderr


def test_every_shared_parser_takes_negative_values_and_still_refuses_unknown_options():
    from sim_bridge.sim_cli import build_parser as sim_parser

    p = cli.parser("x", "test", bus_mode=None)
    p.add_argument("--center")
    p.add_argument("--tile")
    args = p.parse_args(["--center", "-50,20", "--tile", "-.5,-1,3,4"])
    assert (args.center, args.tile) == ("-50,20", "-.5,-1,3,4")
    with pytest.raises(SystemExit):
        p.parse_args(["--center", "-x"])  # an option, still unknown
    assert sim_parser().parse_args(["--region", "-100,-100,0,100", "--loc-bias", "-1,2"]).region == "-100,-100,0,100"
