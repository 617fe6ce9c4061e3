"""The agents' guard after a transient slack reading (a loaded machine: one arm's move lands
after the other arm's read).

Numbers from a failed ``comanip demo --processes`` run (follower.jsonl): at k=137 the follower,
late, read after the leader's move (148.7 mN, the bench's truth then), stepped towards the
leader, and at k=138 read its own move before the leader's next one: a truly slack wire
(0 mN). The guard took the fall for a possible tare and kept a suspected offset of ~194 mN;
in transport the wire never showed itself slack again, so the offset stayed (the slack probe,
since, settles it within a few cycles; these tests replay the log as it was). At k=265 the
reading was 259 mN, the worst force (reading + offset) above the limit, and the guard held
every step, even the follower's step towards the leader: the follower froze, the leader crept
up to the limit and both agents latched ``held_at_limit`` (exit 4).
"""

from __future__ import annotations

import numpy as np

from comanip.hardware.agent import make_guard
from comanip.scenarios import load_scenario

# k, force (mN), seq, position (um), planned (um): the follower's log
STEPS = [
    (136, [69.908, 50.052, 29.953], 1462, [-103.95, 134.55, 488.6], [1.64647, 1.661295, -2.158757]),
    (137, [148.674, 106.215, 64.067], 1478, [-102.3, 136.2, 486.45], [1.59701, 2.357402, 2.279425]),
    (138, [0.048, -0.016, -0.008], 1482, [-100.7, 138.55, 488.75], [-1.523552, -2.667162, -0.487533]),
    (139, [79.594, 56.945, 34.29], 1492, [-101.25, 137.6, 488.6], [-0.304613, 0.209206, 0.695234]),
]
K265 = ([198.899, 141.986, 85.467], 2752, [13.45, 287.25, 518.6], [1.095243, 0.624658, 0.887332])


def _guard_at_265():
    g = make_guard("follower", load_scenario("paper"), tare_watch=True)
    for _k, force, seq, pos, planned in STEPS:
        g.filter(np.array(planned), np.array(force), seq, np.array(pos))
    return g


def test_a_suspected_offset_does_not_freeze_an_arm_above_the_limit():
    g = _guard_at_265()
    force, seq, pos, planned = K265
    f = np.array(force)
    assert np.linalg.norm(g.offset_mN) > 100            # the transient slack left an offset
    worst = float(np.linalg.norm(f + g.offset_mN))
    assert worst > g.limit_mN                            # the guard's worst force: above its limit
    out = g.filter(np.array(planned), f, seq, np.array(pos))
    # the step towards the leader (it shortens the wire whichever way it points) is the way down:
    # since the slack probe it is the probe's move, towards the leader too
    assert np.linalg.norm(out) > 0.5 * np.linalg.norm(planned), (out, g.reason)
    assert g.predicted_force_norm(f, out, g.offset_mN) <= worst + g.error_mN + 1e-9


def test_above_the_limit_a_step_that_lengthens_the_wire_is_never_let_through():
    """Held, or replaced by the slack probe's move towards the leader: never away from it."""
    g = _guard_at_265()
    force, seq, pos, planned = K265
    f = np.array(force)
    worst = float(np.linalg.norm(f + g.offset_mN))
    out = g.filter(-np.array(planned), f, seq, np.array(pos))
    assert float(np.dot(out, f)) >= 0.0, out            # never away from the leader
    assert g.predicted_force_norm(f, out, g.offset_mN) <= worst + g.error_mN + 1e-9


def test_the_arm_does_not_latch_held_at_limit_while_it_can_back_off():
    # The read-back never changes here, so since the slack probe each call is a probe round
    # that does not arrive: a stage that cannot make the probe keeps the suspicion, unlatched
    # (docs/robust.md, "The slack probe").
    g = _guard_at_265()
    force, seq, pos, planned = K265
    for i in range(g.max_held_steps + 5):        # the same reading again and again, as when frozen
        g.filter(np.array(planned), np.array(force), seq + 10 * (i + 1), np.array(pos))
    assert not g.stopped, g.reason
