"""Screening's continuity checks (``core/continuity.py``): a station's own stream breaking
physics (a position jump, an object appearing out of or vanishing into space its own sensors
saw free) holds it out with no witness, until another agent vouches for what broke; honest
noise, missed detections and objects entering or leaving the sensor range do not."""

from __future__ import annotations

import math

import numpy as np

from cp_fusion_server.config import ServerConfig
from cp_fusion_server.core.inputs import AgentInput
from cp_fusion_server.core.pipeline import FusionCore
from cp_fusion_server.core.screening import ScreeningConfig

STEP = 10**8  # 10 Hz


def _core(**over) -> FusionCore:
    return FusionCore(
        ServerConfig(region={"grid_size": 120}, fusion={"screening": ScreeningConfig(**over)}).fusion_config()
    )


def _agent(sid: int, k: int, x: float, y: float, objs=(), vx: float = 0.0, rng: float = 20.0) -> AgentInput:
    o = np.array([[ox, oy, ovx, 0.0, 0.0, 4.5, 1.8, 1.0] for ox, oy, ovx in objs]).reshape(-1, 8)
    return AgentInput(
        sid, (k + 1) * STEP, x, y, 0.0, vx=vx, pos_std=0.5, sensors=[(2 * math.pi, rng, 0, 0, 0)], objects=o
    )


def _run(core: FusionCore, frames) -> list[dict]:
    """Step the core over ``frames`` (lists of inputs); each step's reports by station."""
    return [{r.station_id: r for r in core.step((k + 1) * STEP, fr).reports} for k, fr in enumerate(frames)]


def _driving(n: int, shift_from: int | None, back_at: int | None = None, seed: int = 3) -> list[list[AgentInput]]:
    """Station 1 drives east at 5 m/s along y = 0 with white position noise (sigma 0.5 m);
    station 2 stands at (0, 8); each reports the other's box where it truly is. From
    ``shift_from`` (to ``back_at``) station 1 says it is 4 m further east."""
    noise = np.random.default_rng(seed).normal(0.0, 0.5, (n, 2))
    frames = []
    for k in range(n):
        x = -15.0 + 0.5 * k
        lie = shift_from is not None and shift_from <= k < (back_at if back_at is not None else n)
        me = _agent(1, k, x + noise[k, 0] + (4.0 if lie else 0.0), noise[k, 1], [(0.0, 8.0, 0.0)], vx=5.0)
        frames.append([me, _agent(2, k, 0.0, 8.0, [(x, 0.0, 5.0)])])
    return frames


def test_honest_noise_breaks_nothing():
    steps = _run(_core(), _driving(60, None))
    assert not any(set(r.screen_flags) & {"jump", "appear", "vanish", "held"} for s in steps for r in s.values())


def test_a_position_jump_holds_the_station_out_until_another_agent_sees_it_there():
    steps = _run(_core(), _driving(60, 20, back_at=40))
    first = min(k for k, s in enumerate(steps) if "jump" in s[1].screen_flags)
    assert 20 <= first <= 26  # seen once the later half of the window has moved over the jump
    # held out the whole time it lies, though nothing but its own past contradicts it
    assert all(s[1].excluded and s[1].trust_weight == 0.0 for s in steps[first:40])
    assert all("held" in s[1].screen_flags for s in steps[first + 6 : 40])
    assert not any(s[2].excluded for s in steps)
    # back where station 2 sees it: vouched for, no longer held, and back in the grid
    assert not any("held" in s[1].screen_flags for s in steps[41:])
    assert not steps[-1][1].excluded


def test_without_the_hold_a_jump_is_one_flag_among_others():
    steps = _run(_core(hold=False), _driving(60, 20))
    assert any("jump" in s[1].screen_flags for s in steps)
    assert not any("held" in s[1].screen_flags for s in steps)


def _standing(n: int, objs_at) -> list[list[AgentInput]]:
    """Station 3 stands at the origin (20 m, 360 degrees); ``objs_at(k)`` its objects at step k.
    Station 4 stands at (0, -26) with an 8 m sensor: neither sees the other."""
    return [[_agent(3, k, 0.0, 0.0, objs_at(k)), _agent(4, k, 0.0, -26.0, rng=8.0)] for k in range(n)]


def test_an_object_appearing_in_its_own_free_space_holds_it_out():
    steps = _run(_core(), _standing(30, lambda k: [(10.0, 0.0, 0.0)] if k >= 12 else []))
    flagged = [k for k, s in enumerate(steps) if "appear" in s[3].screen_flags]
    assert flagged == [16]  # reported in 5 reports in a row, after 5 that saw its place free
    assert not any(s[3].excluded or s[3].screen_flags for s in steps[:16])
    assert all(s[3].excluded for s in steps[16:]) and not any(s[4].excluded for s in steps)


def test_an_appeared_object_another_agent_sees_releases_the_hold():
    frames = _standing(40, lambda k: [(10.0, 8.0, 0.0)] + ([(10.0, 0.0, 0.0)] if k >= 12 else []))
    for k in range(40):  # a parked car station 3 sees all along turns its sensor on at 25: it sees the object too
        frames[k].append(
            _agent(
                5, k, 10.0, 8.0, [(10.3, 0.2, 0.0), (0.0, 0.0, 0.0)] if k >= 25 else [], rng=20.0 if k >= 25 else 0.5
            )
        )
    steps = _run(_core(), frames)
    assert steps[24][3].excluded
    assert not any("held" in s[3].screen_flags for s in steps[26:]) and not steps[-1][3].excluded


def test_objects_entering_from_the_range_edge_and_missed_detections_break_nothing():
    def objs(k: int):
        out = []
        x = 26.0 - 0.8 * k  # drives in from beyond the 20 m range
        if abs(x) <= 19.5:
            out.append((x, 2.0, -8.0))
        if k % 7 not in (3, 4):  # a standing car missed in two steps of every seven
            out.append((-9.0, -4.0, 0.0))
        return out

    steps = _run(_core(), _standing(50, objs))
    assert not any(set(s[3].screen_flags) & {"appear", "vanish", "held"} for s in steps)


def test_an_object_vanishing_into_its_own_free_space_holds_it_out():
    steps = _run(_core(), _standing(30, lambda k: [(8.0, 0.0, 0.0)] if k < 10 else []))
    flagged = [k for k, s in enumerate(steps) if "vanish" in s[3].screen_flags]
    assert flagged == [14]  # after five reports without it, each seeing its place free
    assert not any(s[3].excluded or s[3].screen_flags for s in steps[:14])
    assert all(s[3].excluded for s in steps[14:])


def test_an_object_driving_out_of_range_does_not_vanish():
    def objs(k: int):
        x = 8.0 + 1.0 * k  # 10 m/s away, reported while in range
        return [(x, 0.0, 10.0)] if x <= 19.5 else []

    steps = _run(_core(), _standing(30, objs))
    assert not any(set(s[3].screen_flags) & {"vanish", "held"} for s in steps)


def test_hold_max_s_bounds_a_hold_no_one_can_vouch_for():
    frames = _standing(60, lambda k: [(10.0, 0.0, 0.0)] if k >= 12 else [])
    held, bounded = _run(_core(), frames), _run(_core(hold_max_s=1.0), frames)
    assert all(s[3].excluded for s in held[16:])
    assert bounded[20][3].excluded and not bounded[-1][3].excluded
    assert not any("held" in s[3].screen_flags for s in bounded[27:])


def test_a_car_passing_the_ghost_does_not_carry_the_hold_away():
    """The followed ghost jitters by 0.9 m; a real car passes 0.3 m from its mean place and
    leaves the range: which box is the ghost is not guessed, so the hold stays on it."""

    def objs(k: int):
        out = [(10.0, 0.9 * (-1) ** k, 0.0)] if k >= 12 else []
        x = -26.0 + 1.0 * k  # 10 m/s, in from beyond the range, out again past it
        if abs(x) <= 19.5:
            out.append((x, 0.3, 10.0))
        return out

    steps = _run(_core(), _standing(60, objs))
    assert [k for k, s in enumerate(steps) if "appear" in s[3].screen_flags] == [16]
    assert all("held" in s[3].screen_flags for s in steps[17:])
