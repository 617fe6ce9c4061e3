"""pyNetFT (PyPI ``pynetft``, ATI Net F/T's maintained client) as the agent's sensor backend.

``comanip agent --sensor-backend pynetft`` reads the box through :class:`PyNetFTSensor`, which
gives the agent what :class:`~comanip.hardware.netft.NetFTClient` gives (``start``, ``read``,
``read_mean``, ``bias``, ``stats``, ``close``; :class:`~comanip.hardware.netft.Reading` in mN,
:class:`~comanip.hardware.netft.SensorTimeout` when nothing new comes in time) over
``pynetft.Client`` (2.x: a native RDT receiver on its own thread, a queue of samples).

What pyNetFT does its own way, and what this adapter makes of it (read from pynetft 2.1.3's
source):

- Scale: the agent resolves the calibration once, for either backend (``--calibration``, else
  ``--counts-per-force`` and ``--force-unit``) and hands it to pyNetFT as
  ``Config.calibration_override`` in newtons, so pyNetFT fetches no page of its own and both
  backends read the same mN.
- Newest record: a queue of one sample (pyNetFT drops the older ones) for :meth:`read`; with
  ``average=True`` a queue of 8192 that :meth:`read_mean` drains.
- Faulty records: pyNetFT takes a record whose status has a serious bit (the box's fault bit
  0x80000000) as a fault of the stream. This adapter uses its ``FAIL_STOP`` policy: the stream
  ends and the next read raises :class:`SensorTimeout` naming the fault (the agent then stops,
  exit 3), where the project's client returns the record with its status for the guard to hold.
  Its ``RECONNECT`` policy delivers that record but restarts the stream 0.25 s later, past the
  agent's sensor timeout: the same end, later.
- Counters: :attr:`stats` is a :class:`~comanip.hardware.netft.NetFTStats` of pyNetFT's health
  (``ft_restart_count`` as ``resyncs``, so that the agent's staleness check follows a stream the
  box renumbered, as it does with the project's client).
"""

from __future__ import annotations

import time

import numpy as np

from comanip.hardware.netft import RDT_PORT, NetFTStats, Reading, SensorTimeout

__all__ = ["PyNetFTSensor", "require"]

#: Samples queued for :meth:`PyNetFTSensor.read_mean` (a box at 7 kHz fills it in over a second).
MEAN_QUEUE = 8192


def require():
    """The ``pynetft`` module, or ImportError with a one-line hint naming the extra."""
    try:
        import pynetft
    except ImportError:
        raise ImportError("--sensor-backend pynetft needs pyNetFT: pip install -e '.[pynetft]'") from None
    return pynetft


class PyNetFTSensor:
    """One Net F/T box through ``pynetft.Client``, read as :class:`~comanip.hardware.netft.NetFTClient` is.

    ``counts_per_force`` / ``counts_per_torque`` and ``force_unit_mN`` (mN per force unit of the
    box) scale counts as the project's client does; ``timeout_s`` (s) is the default wait of a
    read; ``stream_timeout_s`` (s) pyNetFT's own receive timeout, after which it ends a silent
    stream for good (from the START on: the first record may take a while);
    ``average``: queue every sample for :meth:`read_mean`.
    Not thread-safe: one thread owns it.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = RDT_PORT, counts_per_force: float = 1e6,
                 counts_per_torque: float = 1e6, force_unit_mN: float = 1000.0, timeout_s: float = 0.1, *,
                 average: bool = False, stream_timeout_s: float = 5.0):
        pynetft = require()
        self._pynetft = pynetft
        self._box = (host, int(port))
        self.timeout_s = float(timeout_s)
        # counts per newton, whatever the box's unit: pyNetFT then reports N, and N * 1000 is mN
        calibration = pynetft.Calibration(counts_per_force_unit=float(counts_per_force) * 1000.0 / float(force_unit_mN),
                                          counts_per_torque_unit=float(counts_per_torque),
                                          force_unit=pynetft.ForceUnit.NEWTON,
                                          torque_unit=pynetft.TorqueUnit.NEWTON_MILLIMETER)
        config = pynetft.Config(sensor_host=host, rdt_port=int(port), receive_timeout=float(stream_timeout_s),
                                deliver_samples_with_error_status=True,
                                recovery_policy=pynetft.RecoveryPolicy.FAIL_STOP,
                                calibration_override=calibration)
        try:
            self._client = pynetft.Client(config, queue_size=MEAN_QUEUE if average else 1)
        except pynetft.NetFTError as e:
            raise ValueError(f"pynetft: {e}") from None
        self._started = False
        self._closed = False

    # -- commands

    def start(self) -> None:
        """Start the stream (pyNetFT's receiver thread sends the box its START)."""
        try:
            self._client.start()
        except (self._pynetft.NetFTError, OSError) as e:
            raise SensorTimeout(f"pynetft could not start {self._box[0]}:{self._box[1]}: {e}") from None
        self._started = True

    def stop(self) -> None:
        """Stop the stream."""
        self._client.stop()
        self._started = False

    def bias(self) -> None:
        """Tare the sensor (RDT command 0x0042) through pyNetFT."""
        self._client.bias()

    # -- reading

    def _reading(self, sample) -> Reading:
        force = np.asarray(sample.force, float) * 1000.0            # N -> mN
        torque = np.asarray(sample.torque, float)
        force.setflags(write=False)
        torque.setflags(write=False)
        return Reading(force, torque, int(sample.rdt_sequence), int(sample.ft_sequence), int(sample.status),
                       sample.received_at_ns * 1e-9)

    def _next(self, timeout_s: float):
        """The next queued sample, waiting up to ``timeout_s`` (s); None when none came."""
        pynetft = self._pynetft
        try:
            return next(self._client.samples(timeout=max(float(timeout_s), 0.0)))
        except TimeoutError:
            return None
        except StopIteration:
            raise SensorTimeout(f"pynetft: the stream from {self._box[0]}:{self._box[1]} is closed") from None
        except pynetft.SensorFaultError as e:
            raise SensorTimeout(f"pynetft stopped the stream from {self._box[0]}:{self._box[1]}: "
                                f"{e.fault_code.value} ({e.health.last_error or 'no detail'})") from None
        except pynetft.NetFTError as e:
            raise SensorTimeout(f"pynetft: {e}") from None

    def read(self, timeout_s: float | None = None) -> Reading:
        """The newest sample since the last call (waiting up to ``timeout_s`` s, default the
        sensor's, for one); :class:`SensorTimeout` when none comes in time."""
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        sample = None
        while True:                  # the newest of those queued (one, unless averaging)
            newer = self._next(0.0)
            if newer is None:
                break
            sample = newer
        if sample is None:
            sample = self._next(timeout)
        if sample is None:
            raise SensorTimeout(f"no Net F/T record from {self._box[0]}:{self._box[1]} within {timeout:g} s (pynetft)")
        return self._reading(sample)

    def read_mean(self, timeout_s: float | None = None) -> Reading:
        """The mean of every sample since the last call, as one :class:`Reading` (the newest one's
        sequence numbers and time, the OR of their statuses); waits as :meth:`read` does."""
        timeout = self.timeout_s if timeout_s is None else float(timeout_s)
        samples = []
        deadline = time.monotonic() + timeout
        while True:
            s = self._next(0.0 if samples else max(deadline - time.monotonic(), 0.0))
            if s is None:
                break
            samples.append(s)
        if not samples:
            raise SensorTimeout(f"no Net F/T record from {self._box[0]}:{self._box[1]} within {timeout:g} s (pynetft)")
        newest = self._reading(samples[-1])
        force = np.mean([s.force for s in samples], axis=0) * 1000.0
        torque = np.mean([s.torque for s in samples], axis=0)
        force.setflags(write=False)
        torque.setflags(write=False)
        status = 0
        for s in samples:
            status |= int(s.status)
        return Reading(force, torque, newest.rdt_sequence, newest.ft_sequence, status, newest.t_received)

    @property
    def stats(self) -> NetFTStats:
        """pyNetFT's health as :class:`~comanip.hardware.netft.NetFTStats`."""
        h = self._client.health()
        return NetFTStats(h.received_count, h.delivered_count, h.lost_count, h.out_of_order_count,
                          h.malformed_count, h.ft_restart_count, float(h.receive_rate_hz))

    def close(self) -> None:
        """Stop the stream and the receiver; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._client.stop()
        except Exception:
            pass

    def __enter__(self) -> "PyNetFTSensor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"PyNetFTSensor({self._box[0]!r}, {self._box[1]})"
