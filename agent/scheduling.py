"""How a robot process shares a loaded machine: its zenoh threads before its brain.

A robot process runs two kinds of threads. zenoh's own (``rx-*``, ``tx-*``, ``net-*``, ``app-*``)
receive and send every sample, run our subscriber callbacks (which only note what came,
``agent.wakeup``) and keep the session's lease alive; the Python main thread decides (the BINN
fields, the gossip's SOM: milliseconds a tick). On a machine with more robots than cores every
thread waits on a run queue, and a sample that waits behind another robot's decision is late for
everyone who needs it, and a keep-alive that waits past the lease makes the robot falsely dead.

So once the session is open (zenoh's threads exist and keep the nice value they were created
with), ``yield_main_thread`` raises the nice value of the calling thread only (Linux nice values
are per thread: ``setpriority(PRIO_PROCESS, tid)``) by ``ROBOT_MAIN_NICE``: the scheduler then
runs a woken zenoh thread, of any robot, before a deciding main thread. Raising one's own nice
value needs no privilege. The GIL is the other wait of a callback (CPython makes a waiting thread
wait up to ``sys.getswitchinterval()`` for a busy main thread to let go), so the switch interval
drops to ``CALLBACK_SWITCH_INTERVAL_S``.

Scheduling changes no decision: lockstep runs stay a function of (scenario, seed).
``SHOAL_ROBOT_MAIN_NICE`` (an integer >= 0; 0: leave the thread as it is) overrides the increment,
for A/B measurements (``shoal bench scale``).
"""

from __future__ import annotations

import os
import sys
import threading

__all__ = ["ROBOT_MAIN_NICE", "CALLBACK_SWITCH_INTERVAL_S", "main_nice_increment", "yield_main_thread"]

ROBOT_MAIN_NICE = 5  # nice increment of a robot's main thread over its zenoh threads
CALLBACK_SWITCH_INTERVAL_S = 0.001  # CPython's default is 0.005 s
ENV_MAIN_NICE = "SHOAL_ROBOT_MAIN_NICE"


def main_nice_increment(environ: dict | None = None) -> int:
    """The increment ``yield_main_thread`` applies: ``SHOAL_ROBOT_MAIN_NICE`` if set, else
    ``ROBOT_MAIN_NICE``. A value that is not an integer in [0, 19] raises ValueError naming it."""
    env = os.environ if environ is None else environ
    raw = env.get(ENV_MAIN_NICE)
    if raw is None:
        return ROBOT_MAIN_NICE
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{ENV_MAIN_NICE}={raw!r}: expected an integer in [0, 19]") from None
    if not 0 <= value <= 19:
        raise ValueError(f"{ENV_MAIN_NICE}={raw!r}: expected an integer in [0, 19]")
    return value


def yield_main_thread(increment: int | None = None) -> int:
    """Raise the calling thread's nice value by ``increment`` (default ``main_nice_increment()``)
    and set the GIL switch interval to ``CALLBACK_SWITCH_INTERVAL_S`` (module doc). Call it after
    the zenoh session is open, from the thread that will decide. Returns the thread's nice value
    now. An increment of 0 changes nothing."""
    step = main_nice_increment() if increment is None else int(increment)
    tid = threading.get_native_id()
    nice = os.getpriority(os.PRIO_PROCESS, tid)
    if step <= 0:
        return nice
    os.setpriority(os.PRIO_PROCESS, tid, min(nice + step, 19))
    sys.setswitchinterval(CALLBACK_SWITCH_INTERVAL_S)
    return os.getpriority(os.PRIO_PROCESS, tid)
