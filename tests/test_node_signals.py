"""A node's SIGTERM handling, with real processes: the stop flag is set outside the signal handler, so
a signal landing while the main thread is inside ``stop.wait()`` cannot deadlock the process."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

# The worst case for a handler that sets the event itself: the main thread spends nearly all its time
# inside Event.wait() holding the event's lock (the recorder's ``node.stop.wait(0.0)``).
CHILD = """
import signal, threading
from omniservo.nodes._node import relay_signals
stop = threading.Event()
why = []
def on_signal(signum, frame):
    why.append(signal.Signals(signum).name)
    stop.set()
relay_signals((signal.SIGTERM, signal.SIGINT), on_signal)
print("ready", flush=True)
while not stop.is_set():
    stop.wait(0.0)
print("stopped by", why[0], flush=True)
"""


def test_sigterm_stops_a_process_busy_in_event_wait():
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for _ in range(8)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "ready"
        time.sleep(0.2)
        for i, p in enumerate(procs):
            p.send_signal(signal.SIGINT if i == 0 else signal.SIGTERM)
        outs = []
        hung = 0
        for p in procs:
            try:
                outs.append(p.communicate(timeout=10)[0])
            except subprocess.TimeoutExpired:
                hung += 1
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert hung == 0, f"{hung} of {len(procs)} processes ignored the signal"
    assert [p.returncode for p in procs] == [0] * len(procs), outs
    assert outs[0].strip() == "stopped by SIGINT"
    assert all(o.strip() == "stopped by SIGTERM" for o in outs[1:]), outs
