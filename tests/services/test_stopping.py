"""A stop request made by a signal handler: never a deadlock, and a waiter wakes at once."""

import os
import signal
import subprocess
import sys
import threading
import time

from fabric_helpers import readline

from services.stopping import StopRequest

# a main thread in a tight wait loop, three threads contending for the GIL: the loop that hung
# 1 time in 60 with threading.Event (the handler ran while the main thread held its lock)
TIGHT_LOOP = """
import sys, threading
from services.stopping import StopRequest
stop = StopRequest()
stop.on_signals()
def busy():
    while True:
        pass
for _ in range(3):
    threading.Thread(target=busy, daemon=True).start()
print("up", flush=True)
while not stop.wait(1e-5):
    pass
"""


def test_wait_times_out_without_a_request_and_returns_early_on_one():
    stop = StopRequest()
    t0 = time.monotonic()
    assert stop.wait(0.2) is False
    assert time.monotonic() - t0 >= 0.2
    threading.Timer(0.1, stop.request).start()
    t0 = time.monotonic()
    assert stop.wait(30) is True
    # early: not the 30 s asked for (it takes 0.1 s and at most one stopping.STEP more)
    assert time.monotonic() - t0 < 10


def test_a_signal_ends_the_wait():
    stop = StopRequest()
    old = signal.getsignal(signal.SIGUSR2)
    try:
        stop.on_signals(signal.SIGUSR2)
        threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGUSR2)).start()
        assert stop.wait(30) is True
    finally:
        signal.signal(signal.SIGUSR2, old)


def test_sigterm_into_a_tight_wait_loop_always_stops_it():
    hung = 0
    for i in range(30):
        proc = subprocess.Popen([sys.executable, "-c", TIGHT_LOOP], stdout=subprocess.PIPE)
        assert readline(proc.stdout, 30) == b"up\n"
        time.sleep(0.01 * (i % 7))
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            hung += 1
            proc.kill()
            proc.wait()
        proc.stdout.close()
    assert hung == 0
