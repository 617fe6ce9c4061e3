"""The hardware protocol layer: Net F/T force sensors and motorised 3-axis stages.

- :mod:`comanip.hardware.netft`: the ATI Net F/T RDT protocol over UDP (codecs, a
  client that returns the newest reading in mN, a simulated box);
- :mod:`comanip.hardware.stage`: the :class:`Stage` protocol, a simulated stage, and a
  line-based ASCII controller protocol with a pyserial driver and a TCP server.

Units: um for positions and steps, mN for forces. Only the standard library and
numpy are imported here; pyserial is imported when a :class:`LineStageDriver` opens
a url.
"""

from comanip.hardware.netft import (
    NetFTClient,
    NetFTServer,
    NetFTServerStats,
    NetFTStats,
    Reading,
    Record,
    SensorTimeout,
    decode_record,
    decode_request,
    encode_record,
    encode_request,
    fetch_calibration,
    force_unit_scale_mN,
    read_calibration,
)
from comanip.hardware.stage import (
    LineStageDriver,
    SimulatedStage,
    Stage,
    StageError,
    StageProtocolError,
    StageServer,
    StageServerStats,
    StageTimeout,
    TravelLimitError,
    check_travel,
)

__all__ = [
    "NetFTClient",
    "NetFTServer",
    "NetFTServerStats",
    "NetFTStats",
    "Reading",
    "Record",
    "SensorTimeout",
    "decode_record",
    "decode_request",
    "encode_record",
    "encode_request",
    "fetch_calibration",
    "force_unit_scale_mN",
    "read_calibration",
    "LineStageDriver",
    "SimulatedStage",
    "Stage",
    "StageError",
    "StageProtocolError",
    "StageServer",
    "StageServerStats",
    "StageTimeout",
    "TravelLimitError",
    "check_travel",
]
