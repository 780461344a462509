"""The QoS profiles of the package's topics, each with the reason for its policies.

Publishers keep a history for late readers, the control loop's own readers ignore it and the
recording readers take it: the three profiles below, used by every node, rig and test.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                 reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""QoS of every publisher of the package.

Reliable, because lockstep needs every sample answered, the estimator's finite differences
need every sample, and the recorder must lose nothing; a reliable publisher still serves
best-effort subscribers (``ros2 topic echo --qos-reliability best_effort``), while the reverse
does not match, so reliable is the choice that works with every reader. KEEP_LAST 1000 keeps
10 s of samples at 100 Hz (about 2 s at lockstep speed): a reliable writer can only resend
what its history still holds, so a reader that stalls catches up without loss. Transient
local, so that a recording reader that matches late (discovery under load can take seconds)
still receives the samples published before it matched; the control loop's own readers are
volatile (:data:`SUBSCRIPTION_QOS`) and never see such history.
"""

SUBSCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
"""QoS of the control loop's subscriptions (plant, controller, reference).

Volatile: a node that starts or restarts late must not act on the samples or commands stored
for late joiners (a restarted plant would otherwise apply a second of old commands).
"""

COLLECTOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Recording readers (run collector, recorder): transient local, to receive what the
publishers stored for late joiners, so a reader matched after the first samples misses none."""
