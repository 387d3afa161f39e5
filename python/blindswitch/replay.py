"""A recorded trial's ticks through a model file, against what the policy on the bus published.

    python -m blindswitch.replay --model models/variant-i.safetensors recordings/trials/*.mcap

For each recording (the supervisor's per-trial MCAP files) it takes the ticks the policy
answered (its ``PolicyOutput`` stamps, in order), steps the NumPy model from a fresh state on
the recorded ``HandState`` and ``TactileFeatures`` of those ticks, and prints the largest
difference to the recorded outputs and commands. A policy of another implementation (the
Rust service, a PyTorch port) that computes the model file's function differs by float
rounding only; exit status 1 where a difference passes ``--tolerance``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from blindswitch import keys, messages
from blindswitch.cdr import DecodeError, stamp_of
from blindswitch.model import Model, Policy
from blindswitch.timing import is_tick

#: The topics the policy reads and writes.
POLICY_TOPICS = ["hand/state", "tactile/features", "policy/output", "hand/command"]

@dataclass
class Replay:
    """How far a recording's policy outputs are from the model's, per field (max |diff|)."""

    recording: str
    ticks: int = 0
    model_ids: set = field(default_factory=set)
    diff: dict = field(default_factory=lambda: dict.fromkeys(["predicted", "attention", "hidden", "target_rad", "effort"], 0.0))

    def worst(self) -> float:
        return max(self.diff.values())

    def line(self) -> str:
        parts = ", ".join(f"{k} {v:.2e}" for k, v in self.diff.items())
        return f"{self.recording}: {self.ticks} ticks (recorded by {', '.join(sorted(self.model_ids))}); max |diff|: {parts}"


def read_topics(path: str | Path, topics: list[str]) -> dict[str, dict[int, object]]:
    """A recording's messages of ``topics`` at policy ticks (the first at each stamp), by
    topic and stamp; a message that does not decode is reported and skipped."""
    wanted = {t: getattr(messages, keys.TOPICS[t]) for t in topics}
    out: dict[str, dict[int, object]] = {t: {} for t in topics}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            parts = channel.topic.split("/")
            topic = "/".join(parts[2:4]) if len(parts) == 4 and parts[0] == "bs" else None
            cls = wanted.get(topic)
            # A frame between ticks is not decoded at all.
            stamp = stamp_of(message.data)
            if cls is None or stamp is None or not is_tick(stamp):
                continue
            try:
                m = cls.decode(message.data)
            except DecodeError as e:
                print(f"{path}: skipped a malformed {topic} message: {e}", file=sys.stderr)
                continue
            out[topic].setdefault(m.stamp_ns, m)
    return out


def replay(model: Model, path: str | Path, targets: str = "force") -> Replay:
    """Steps ``model`` through the ticks the recording's policy answered."""
    ticks = read_topics(path, POLICY_TOPICS)
    policy = Policy(model, targets)
    policy.reset()
    r = Replay(str(path))
    for stamp in sorted(ticks["policy/output"]):
        want = ticks["policy/output"][stamp]
        hand, feat = ticks["hand/state"].get(stamp), ticks["tactile/features"].get(stamp)
        if hand is None or feat is None:
            raise ValueError(f"{path}: tick {stamp} has a policy output but no recorded hand state or features")
        out = policy.step(hand.position_rad, hand.torque, feat.whole, feat.thumb)
        r.model_ids.add(want.model_id)
        r.ticks += 1
        pairs = [("predicted", out.predicted, want.predicted), ("attention", out.attention, want.attention), ("hidden", out.hidden, want.hidden)]
        cmd = ticks["hand/command"].get(stamp)
        if cmd is not None:
            pairs += [("target_rad", out.target_rad, cmd.target_rad), ("effort", out.effort, cmd.effort)]
        for name, got, rec in pairs:
            r.diff[name] = max(r.diff[name], float(np.max(np.abs(np.asarray(got, np.float64) - np.asarray(rec, np.float64)))))
    return r


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m blindswitch.replay",
        description=__doc__.split("\n\n")[1].strip() if __doc__ else None,
    )
    parser.add_argument("--model", required=True, help="the model file the recorded policy ran")
    parser.add_argument("--targets", choices=["force", "position"], default="force")
    parser.add_argument("--tolerance", type=float, default=1e-5, help="largest |diff| accepted (default 1e-5)")
    parser.add_argument("recordings", nargs="+", help="per-trial MCAP recordings")
    args = parser.parse_args(argv)
    model = Model(args.model)
    worst = 0.0
    for path in args.recordings:
        r = replay(model, path, args.targets)
        print(r.line())
        if r.ticks == 0:
            print(f"{path}: no policy outputs recorded", file=sys.stderr)
            return 1
        worst = max(worst, r.worst())
    print(f"largest difference {worst:.2e} (tolerance {args.tolerance:.0e})")
    return 0 if worst <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
