"""Reads the hand and commands it from Python: the bus's two directions in a few lines.

    python python/examples/hand_io.py --count 3                        # open bus on loopback
    python python/examples/hand_io.py --connect tls/rig:7447 --tls-dir tls/bundles/policy --identity policy

Prints the first ``--count`` HandState messages as JSON lines, then publishes ``--commands``
HandCommands (hold, at 50 Hz) and says how many went out.
"""

import argparse
import json
import threading
import time

from blindswitch import bus
from blindswitch.messages import HandCommand

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--connect", default=bus.DEFAULT_CONNECT)
parser.add_argument("--tls-dir")
parser.add_argument("--identity")
parser.add_argument("--rig-id", default="sim0")
parser.add_argument("--count", type=int, default=3)
parser.add_argument("--commands", type=int, default=25)
parser.add_argument("--timeout", type=float, default=20.0)
args = parser.parse_args()

session = bus.open_session(args.connect, args.tls_dir, args.identity)
seen, done = [], threading.Event()


def on_state(state):
    if len(seen) < args.count:
        seen.append(state)
        d = state.to_dict()
        print(json.dumps({k: d[k] for k in ("stamp_ns", "seq", "source", "position_rad", "torque")}), flush=True)
    if len(seen) >= args.count:
        done.set()


sub = bus.subscribe(session, args.rig_id, "hand/state", on_state)
if not done.wait(args.timeout):
    raise SystemExit(f"hand_io: {len(seen)} of {args.count} hand states in {args.timeout} s")
sub.undeclare()
pub = bus.Publisher(session, args.rig_id, "hand/command", f"{args.rig_id}/example")
time.sleep(0.5)  # let the hub's routes to the subscribers settle
for _ in range(args.commands):
    pub.publish(HandCommand(mode=HandCommand.MODE_HOLD, target_rad=[0.25] * 16), stamp_ns=seen[-1].stamp_ns)
    time.sleep(0.02)
print(json.dumps({"published": pub.published}), flush=True)
session.close()
