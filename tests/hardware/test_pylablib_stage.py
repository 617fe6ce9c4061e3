"""PylablibStage over objects with pylablib's method names: single-axis devices in steps, a
multi-axis device in m with ``axis=``, one that takes the axis first, and (where pylablib
imports) a device built on pylablib's own IMultiaxisStage with its axis multiplexing."""

from __future__ import annotations

import numpy as np
import pytest

from comanip.hardware.pylablib_stage import PylablibStage
from comanip.hardware.stage import Stage, StageError, StageProtocolError, StageTimeout, TravelLimitError


class Motor:
    """A single-axis device (Standa, Kinesis): steps, no axis argument."""

    def __init__(self, moving_polls: int = 0):
        self.position, self.calls, self.moving_polls, self.polls = 0.0, [], moving_polls, 0

    def move_to(self, position):
        self.calls.append(("move_to", position))
        self.position = position

    def move_by(self, distance):
        self.calls.append(("move_by", distance))
        self.position += distance

    def get_position(self):
        return self.position

    def is_moving(self):
        self.polls += 1
        return self.polls <= self.moving_polls

    def stop(self, immediate=False):
        self.calls.append(("stop",))


class Controller:
    """A multi-axis device in m with the axis as a keyword (PI, SmarAct MCS2)."""

    def __init__(self):
        self.position = {0: 0.0, 1: 0.0, 2: 0.0}
        self.stops = []

    def move_to(self, position, axis=None):
        self.position[axis] = position

    def get_position(self, axis=None):
        return self.position[axis]

    def is_moving(self, axis=None):
        return False

    def stop(self, axis=None):
        self.stops.append(axis)


class AxisFirst(Controller):
    """A multi-axis device that takes the axis first (Attocube ANC350, Newport picomotor)."""

    def move_to(self, axis, position):
        self.position[axis] = position

    def move_by(self, axis, dist):
        self.position[axis] += dist

    def get_position(self, axis="all"):
        return self.position[axis]

    def is_moving(self, axis="all"):
        return False

    def stop(self, axis="all"):
        self.stops.append(axis)


def test_single_axis_devices_in_steps_with_signs():
    motors = [Motor(), Motor(), Motor()]
    stage = PylablibStage(motors, units_per_um=(10, 10, 20), signs=(1, -1, 1), integer=True,
                          travel_um=[[-100, 100]] * 3)
    assert isinstance(stage, Stage)
    stage.move_to([1.25, 2.0, -0.5])
    assert [m.position for m in motors] == [12.0, -20.0, -10.0]        # 12.5 steps -> 12 (ties to even)
    np.testing.assert_allclose(stage.get_position(), [1.2, 2.0, -0.5])
    stage.move_by([0.0, 1.0, 0.0])
    assert motors[1].calls[-1] == ("move_by", -10.0) and motors[0].calls[-1] == ("move_to", 12.0)
    stage.stop()
    assert all(m.calls[-1] == ("stop",) for m in motors)


def test_a_multiaxis_device_in_m_through_its_axis_keyword_or_first_argument():
    for device in (Controller(), AxisFirst()):
        stage = PylablibStage.multiaxis(device, axes=(2, 0, 1), units_per_um=1e-6, travel_um=[[-50, 50]] * 3)
        back = stage.move_to_and_wait([10.0, -20.0, 30.0], 0.1)
        assert device.position == pytest.approx({2: 10e-6, 0: -20e-6, 1: 30e-6})
        np.testing.assert_allclose(back, [10.0, -20.0, 30.0])
        stage.move_by([1.0, 0.0, 0.0])           # AxisFirst's move_by, Controller's move_to from the position
        assert device.position[2] == pytest.approx(11e-6)
        assert not stage.is_moving()
        stage.stop()
        assert device.stops == [2, 0, 1]


def test_travel_and_bad_vectors_are_refused_before_any_call():
    motors = [Motor(), Motor(), Motor()]
    stage = PylablibStage(motors, units_per_um=1, travel_um=[[-10, 10]] * 3)
    with pytest.raises(TravelLimitError, match="axis z: target 11 um is above the travel limit 10 um"):
        stage.move_to([0, 0, 11])
    with pytest.raises(TravelLimitError):
        stage.move_by([0, -10.5, 0])
    with pytest.raises(ValueError, match="must be finite"):
        stage.move_to([np.nan, 0, 0])
    assert all(m.calls == [] for m in motors)


def test_wait_move_polls_and_times_out_with_a_stop():
    motors = [Motor(moving_polls=3), Motor(), Motor()]
    stage = PylablibStage(motors, units_per_um=1, poll_s=0.0)
    stage.wait_move(1.0)
    assert motors[0].polls == 4
    motors[0].moving_polls = 10**9
    with pytest.raises(StageTimeout, match="still moving after 0.01 s"):
        stage.wait_move(0.01)
    assert all(m.calls[-1] == ("stop",) for m in motors)


def test_a_device_error_or_a_bad_position_is_one_line():
    class Broken(Motor):
        def move_to(self, position):
            raise RuntimeError("controller\nsays no")

    class Garbage(Motor):
        def get_position(self):
            return "nan"

    with pytest.raises(StageError, match=r"^pylablib Broken.move_to \(frame x\): controller says no$"):
        PylablibStage([Broken(), Motor(), Motor()], 1).move_to([0, 0, 0])
    with pytest.raises(StageProtocolError, match=r"Garbage.get_position \(frame y\) gave 'nan', not a finite number"):
        PylablibStage([Motor(), Garbage(), Motor()], 1).get_position()


@pytest.mark.parametrize("kwargs, message", [
    (dict(axes=[Motor(), Motor()]), "expected three entries"),
    (dict(axes=[Motor(), Motor(), object()]), "the device of z \\(object\\) has no move_to"),
    (dict(axes=[Motor()] * 3, units_per_um=0), "nonzero finite"),
    (dict(axes=[Motor()] * 3, signs=(1, 2, 1)), "signs: expected \\+1 or -1"),
])
def test_bad_settings_are_one_line(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PylablibStage(**{"units_per_um": 1, **kwargs})


def test_a_device_on_pylablibs_own_multiaxis_stage():
    S = pytest.importorskip("pylablib.devices.interface.stage")

    class Fake(S.IMultiaxisStage):
        _axes = ["x", "y", "z"]

        def __init__(self):
            super().__init__()
            self.pos = {"x": 0.0, "y": 0.0, "z": 0.0}

        @S.muxaxis(mux_argnames=["position"])
        def move_to(self, position, axis=None):
            self.pos[axis] = position

        @S.muxaxis(mux_argnames=["distance"])
        def move_by(self, distance, axis=None):
            self.pos[axis] += distance

        @S.muxaxis
        def get_position(self, axis=None):
            return self.pos[axis]

        @S.muxaxis
        def is_moving(self, axis=None):
            return False

        @S.muxaxis
        def stop(self, axis=None):
            pass

    device = Fake()
    stage = PylablibStage.multiaxis(device, axes=("y", "x", "z"), units_per_um=1e-6, signs=(1, 1, -1))
    np.testing.assert_allclose(stage.move_to_and_wait([5.0, 6.0, 7.0], 0.1), [5.0, 6.0, 7.0])
    assert device.get_position("all") == pytest.approx([6e-6, 5e-6, -7e-6])     # pylablib's own view
    stage.move_by([0.5, 0, 0])
    assert device.pos["y"] == pytest.approx(5.5e-6)
    stage.stop()
