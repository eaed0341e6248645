"""Reading only the vehicles near a box, from a SUMO run of a whole network.

A per-vehicle subscription costs SUMO work for every vehicle at every step (about as much as
the step itself on a network of a thousand vehicles), and reading them all costs Python work.
``BoxReader`` asks SUMO instead for the vehicles within a radius of the box's centre (a context
subscription around a point of interest: the vehicles *on lanes* within the radius, in id
order) and, one by one, for the vehicles that are off the lanes (parked off the road,
teleporting), which a context subscription, finding vehicles through the lanes, may miss (a
vehicle asked for twice is read once); both give the same values as a vehicle's own
subscription. The radius is the box's half diagonal plus ``margin``: a vehicle
whose centre is in the box at one step was within it at the step before, so a yaw rate
(which needs the last step's heading) is the same as when every vehicle is read.
"""

from __future__ import annotations

import math

__all__ = ["BoxReader"]


class BoxReader:
    POI = "cp_hybrid_read_box"

    def __init__(self, traci, box: tuple[float, float, float, float], variables: tuple, margin: float = 60.0) -> None:
        x0, y0, x1, y1 = box
        self.traci, self.variables = traci, variables
        traci.poi.add(self.POI, (x0 + x1) / 2.0, (y0 + y1) / 2.0, (0, 0, 0, 0))
        radius = 0.5 * math.hypot(x1 - x0, y1 - y0) + margin
        traci.poi.subscribeContext(self.POI, traci.constants.CMD_GET_VEHICLE_VARIABLE, radius, variables)
        self.off_lane: set[str] = set()  # parked off the road or teleporting
        self.subscribed: set[str] = set()  # the ones this reader subscribed to one by one

    def track(self) -> None:
        """After every step: who left the lanes and who came back (kept when both)."""
        sim = self.traci.simulation
        self.off_lane.difference_update(sim.getParkingEndingVehiclesIDList())
        self.off_lane.difference_update(sim.getEndingTeleportIDList())
        self.off_lane.update(sim.getParkingStartingVehiclesIDList())
        self.off_lane.update(sim.getStartingTeleportIDList())

    def forget(self, vid: str) -> None:
        """An arrived vehicle (SUMO drops its subscriptions itself)."""
        self.off_lane.discard(vid)
        self.subscribed.discard(vid)

    def results(self) -> dict:
        """Vehicle id -> subscribed values, in id order: near the box, off the lanes, and any
        vehicle subscribed elsewhere (an external one)."""
        v = self.traci.vehicle
        for vid in self.off_lane - self.subscribed:
            v.subscribe(vid, self.variables)
        for vid in self.subscribed - self.off_lane:
            v.unsubscribe(vid)
        self.subscribed = set(self.off_lane)
        near = self.traci.poi.getContextSubscriptionResults(self.POI)
        one_by_one = v.getAllSubscriptionResults()
        if not one_by_one:
            return near
        merged = {**one_by_one, **near}
        return {k: merged[k] for k in sorted(merged)}
