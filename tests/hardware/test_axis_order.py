"""A controller that runs its axes one after another (a DS102) moves the wire-shortening axes first."""

from __future__ import annotations

import numpy as np

from comanip.hardware.ds102 import DS102Settings, DS102Stage
from comanip.hardware.ds102_sim import DS102Server
from comanip.hardware.stage import SimulatedStage, shortening_first

TRAVEL = ((-100.0, 100.0), (-200.0, 200.0), (-50.0, 50.0))


def test_shortening_first_by_hand():
    # the wire pulls along +x, +y, -z: moving +x and -z shortens it, -y lengthens it
    assert shortening_first([1.0, -1.0, 0.5], [10.0, 10.0, -10.0]) == [0, 2, 1]
    assert shortening_first([0.0, 0.0, 0.0], [1.0, 2.0, 3.0]) == [0, 1, 2]      # nothing to order
    assert shortening_first([1.0, 2.0, 3.0], [np.nan, 0.0, 0.0]) == [0, 1, 2]   # no reading: as is


def test_the_driver_sends_its_axes_in_the_order_it_is_given():
    seen: list[str] = []

    def record(request, reply):
        if "GOABS" in request:
            seen.append(request.split(":")[0])
        return reply

    stage = SimulatedStage(position_um=(0.0, 0.0, 0.0), travel_um=TRAVEL, resolution_um=0.05)
    with DS102Server(stage, axes=(1, 2, 3), reply_filter=record) as server, \
            DS102Stage(server.url, TRAVEL, DS102Settings(axes=(1, 2, 3)), timeout_s=1.0) as drv:
        drv.move_to_and_wait([1.0, 1.0, 1.0], 0.5)
        assert seen == ["AXI1", "AXI2", "AXI3"]                    # by default x, y, z
        seen.clear()
        drv.axis_order = shortening_first([1.0, -1.0, 0.5], [10.0, 10.0, -10.0])
        drv.move_to_and_wait([2.0, 0.0, 1.5], 0.5)
        assert seen == ["AXI1", "AXI3", "AXI2"]                    # the lengthening axis last
        np.testing.assert_array_equal(stage.get_position(), [2.0, 0.0, 1.5])
