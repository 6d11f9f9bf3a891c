"""Prints the controller's latent phase live, one line per tick.

    python examples/live_phase.py [--count N]     # $ISOCHRON_NAMESPACE selects the robot
"""

import argparse
import math

import isochron

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--count", type=int, default=0, help="stop after this many ticks (0: never)")
args = parser.parse_args()

client = isochron.Client()
status = client.status()
print(f"isochrond at {status.rate_hz:.0f} Hz, feedback {'on' if status.feedback_on else 'off'}")
for n, tick in enumerate(client.ticks(), start=1):
    phase = tick.latent[0] % (2 * math.pi)
    bar = "#" * int(40 * phase / (2 * math.pi))
    print(f"tick {tick.seq:7d}  phase {phase:5.3f} rad  correction {tick.correction[0]:+.2e}  {bar}")
    if args.count and n >= args.count:
        break
