"""The QoS profile of the package's topics, with the reason for each policy.

One profile serves every publisher and the control loop's subscriptions: reliable, KEEP_LAST
1000, volatile; the recording readers are the same but deeper (:data:`RECORDING_DEPTH`). Three
names for the three roles (publishers, the control loop's readers, the recording readers), so
that a role whose needs change is changed in one place.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from friction_control.interface import RECORDING_DEPTH

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                 reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
"""QoS of every publisher of the package.

Reliable, because lockstep needs every sample answered, the estimator's finite differences
need every sample, and the recorder must lose nothing; a reliable publisher still serves
best-effort subscribers (``ros2 topic echo --qos-reliability best_effort``), while the reverse
does not match, so reliable is the choice that works with every reader. KEEP_LAST 1000 keeps
10 s of samples at 100 Hz (about 2 s at lockstep speed): a reliable writer can only resend
what its history still holds, so a reader that stalls catches up without loss.

Volatile, so that what a person looks at first shows the present: ``ros2 topic echo``,
``ros2 topic hz``, rqt_plot and Foxglove adopt transient local only when every publisher
offers it, and would then first replay up to 1000 stored samples (``echo --once /clock``
printed a time 10 s old). A recording loses nothing all the same: the plant starts stepping
only once its recording readers are subscribed to every topic of the run and matched
(``wait_for_recorders``), and at the end every node waits until its readers acknowledged what
it published before it exits (``exit_at_end``).
"""

SUBSCRIPTION_QOS = QOS
"""QoS of the control loop's subscriptions (plant, controller, reference).

Volatile: a node that starts or restarts late must not act on old samples or commands (a
restarted plant would otherwise apply a second of old commands); deep, so that a busy node's
queue absorbs a burst instead of dropping samples.
"""

# RECORDING_DEPTH (friction_control.interface), the queue depth of the recording readers on the
# loop's topics (run's collector, the recorder, a rosbag2 that run starts), and why.
#
# A lockstep loop steps as fast as the controller answers (about 1000 samples a second), and
# nothing paces it to its recorders: a recorder that takes fewer messages a second than the
# loop's six topics carry (a loaded machine) falls behind, and a KEEP_LAST reader overwrites the
# oldest message it has not taken yet. With 1000 a recorder sharing two cores with a test
# session lost 160 messages of each topic in a 25 s lockstep run (the backlog passed 1000 after
# about a second); 100 000 holds 100 s of lockstep backlog, 1000 s at 100 Hz. Only what is held
# costs memory (the DYNAMIC history memory policy of the package's Fast DDS profiles, whose
# reader resource limits are unlimited so that the depth, not Fast DDS's default of 5000
# samples, is the bound): at most about 30 MB a topic for the package's messages. Not for
# ``/diagnostics``, whose messages a stranger may make large (:data:`QOS` there).

COLLECTOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECORDING_DEPTH,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
"""Recording readers of the loop's topics (run's collector; the recorder adapts to the
publishers and so requests the same): volatile, since a transient-local reader never matches
a volatile publisher; what was published before it matched is covered by the plant's
start-up wait, not by history; :data:`RECORDING_DEPTH` deep, so that a recorder slower than a
lockstep loop falls behind without losing a message."""


FASTDDS_PROFILES = Path(__file__).with_name('fastdds_profiles.xml')
"""The package's Fast DDS profiles: the DYNAMIC history memory policy, so that a flood of
large messages costs memory only while they are held (the file says why)."""


def use_package_middleware_profiles(environ: MutableMapping[str, str] | None = None) -> bool:
    """Point Fast DDS at :data:`FASTDDS_PROFILES` (call before ``rclpy.init``), unless the
    user configures Fast DDS already (``FASTRTPS_DEFAULT_PROFILES_FILE`` or
    ``RMW_FASTRTPS_USE_QOS_FROM_XML`` set): theirs wins. Whether the package's were set."""
    env = os.environ if environ is None else environ
    if 'FASTRTPS_DEFAULT_PROFILES_FILE' in env or 'RMW_FASTRTPS_USE_QOS_FROM_XML' in env:
        return False
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(FASTDDS_PROFILES)
    env['RMW_FASTRTPS_USE_QOS_FROM_XML'] = '1'  # else rmw_fastrtps ignores the memory policy
    return True
