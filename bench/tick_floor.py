"""
The machine's floor for any periodic loop: how many of the periods of a rate it can serve.

A loop that does nothing but sleep to absolute deadlines on the monotonic clock, with the skip
rule of an rcl timer (the controller's control timer): a wake-up late by less than a
period serves its tick and the next deadline stays on the grid; one late by more serves one
tick, and the ticks it slept through are lost. No rclpy, no DDS, no work: whatever it loses,
the machine took (the scheduler, or on a virtual machine the host, holding the CPU back).
``tick_floor.c`` beside this file is the same loop in C, to show that the interpreter is not the
cause; :func:`c_floor` compiles and runs it where a C compiler is found.

Run: ``python -m bench.tick_floor [--rate HZ] [--seconds S]`` (prints one JSON object), or
beside the nodes, as :mod:`bench.bench_nodes` does, so that both see the same stalls.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from typing import Dict, Optional

HERE = os.path.dirname(os.path.abspath(__file__))
#: A gap between wake-ups longer than this many periods counts as a stall.
STALL_PERIODS = 2


def measure(rate_hz: float = 1000.0, seconds: float = 10.0) -> Dict[str, float]:
    """
    Run the loop for ``seconds``; return what it served.

    ``served_fraction`` is the ticks served over the periods elapsed; ``stalls`` counts the
    gaps longer than :data:`STALL_PERIODS` periods, and ``stalled_fraction`` is the wall time
    they took beyond one period each, over the whole time.
    """
    period = 1.0 / rate_hz
    start = time.monotonic()
    end = start + seconds
    deadline = start + period
    served = missed = stalls = 0
    stalled = 0.0
    previous = start
    while deadline < end:
        delay = deadline - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        now = time.monotonic()
        due = 1 + int((now - deadline) / period)
        served += 1
        missed += due - 1
        if now - previous > STALL_PERIODS * period:
            stalls += 1
            stalled += now - previous - period
        previous = now
        deadline += due * period
    return {'rate_hz': rate_hz, 'seconds': seconds, 'served': served, 'periods': served + missed,
            'served_fraction': served / (served + missed), 'stalls': stalls,
            'stalled_fraction': stalled / seconds}


def c_floor(rate_hz: float = 1000.0, seconds: float = 10.0) -> Optional[Dict[str, float]]:
    """Compile ``tick_floor.c`` and run it; return its figures (None without a C compiler)."""
    compiler = shutil.which('cc') or shutil.which('gcc')
    if compiler is None:
        return None
    with tempfile.TemporaryDirectory(prefix='tick_floor_') as folder:
        binary = os.path.join(folder, 'tick_floor')
        subprocess.run([compiler, '-O2', '-o', binary, os.path.join(HERE, 'tick_floor.c')],
                       check=True, capture_output=True)
        result = subprocess.run([binary, f'{rate_hz:g}', f'{seconds:g}'], check=True,
                                capture_output=True, text=True)
    return json.loads(result.stdout)


def main(argv=None) -> int:
    """Measure the floor; print it as JSON; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rate', type=float, default=1000.0, help='loop rate [Hz]')
    parser.add_argument('--seconds', type=float, default=10.0, help='how long to run [s]')
    arguments = parser.parse_args(argv)
    print(json.dumps(measure(arguments.rate, arguments.seconds)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
