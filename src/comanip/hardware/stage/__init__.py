"""Motorised 3-axis stages (um): one :class:`Stage` protocol and its implementations.

- :mod:`~comanip.hardware.stage.base`: the :class:`Stage` protocol (pylablib's method
  names), the errors and the travel checks every driver uses;
- :mod:`~comanip.hardware.stage.simulated`: :class:`SimulatedStage`, instant moves on a
  step grid, for the simulated bench and tests;
- :mod:`~comanip.hardware.stage.line`: comanip's own line protocol (``MOVA``, ``POS?``,
  ``MOVW``, ...) and its pyserial driver :class:`LineStageDriver`;
- :mod:`~comanip.hardware.stage.server`: :class:`StageServer`, that protocol over TCP in
  front of any stage, on :class:`LineServer`, which other dialects' servers share.

Other implementations: :class:`comanip.hardware.ds102.DS102Stage` (Suruga Seiki
DS102/DS112 controllers) and :class:`comanip.hardware.pylablib_stage.PylablibStage`
(any pylablib stage object). Every name of this package is importable from here.
"""

from comanip.hardware.stage.base import (
    AXES,
    DEFAULT_TRAVEL_UM,
    Stage,
    StageError,
    StageLimitError,
    StageProtocolError,
    StageTimeout,
    TravelLimitError,
    as_travel,
    as_vector,
    check_timeout,
    check_travel,
    one_line,
    shortening_first,
)
from comanip.hardware.stage.line import MAX_LINE_BYTES, MOVW_TIMEOUT_S, LineStageDriver, answer_line, parse_numbers
from comanip.hardware.stage.server import LineServer, StageServer, StageServerStats
from comanip.hardware.stage.simulated import SimulatedStage

#: The stage controllers' dialects the agent drives and the bench serves (``--stage-protocol``):
#: the line protocol (:class:`LineStageDriver`) and Suruga Seiki's DS102/DS112
#: (:class:`comanip.hardware.ds102.DS102Stage`).
STAGE_PROTOCOLS = ("line", "ds102")

__all__ = [
    "STAGE_PROTOCOLS",
    "AXES",
    "DEFAULT_TRAVEL_UM",
    "MAX_LINE_BYTES",
    "MOVW_TIMEOUT_S",
    "Stage",
    "StageError",
    "TravelLimitError",
    "StageLimitError",
    "StageProtocolError",
    "StageTimeout",
    "as_travel",
    "as_vector",
    "check_timeout",
    "check_travel",
    "one_line",
    "shortening_first",
    "SimulatedStage",
    "LineStageDriver",
    "answer_line",
    "parse_numbers",
    "LineServer",
    "StageServerStats",
    "StageServer",
]
