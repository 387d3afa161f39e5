"""The policy service in Python: a model file stepped in NumPy, closed around the hand.

    python -m blindswitch.policy_host --model models/variant-i.safetensors
    python -m blindswitch.policy_host --model variant-i.safetensors \\
        --connect tls/rig-host:7447 --tls-dir policy     # the policy identity's bundle

It takes the Rust policy's place on the bus (``services/policy``) and keeps its rules, so
``blindswitch eval --external`` runs a protocol with it:

- ``policy/start`` resets the LSTM and answers the ticks from ``start_ns`` on; ``policy/stop``
  ends the trial. Both reply with the model's id, ``<name>@<hash>+host=python``, so its
  results are stored apart from the Rust policy's.
- Every 10 Hz tick waits for its ``HandState`` and the encoder's ``TactileFeatures`` stamped
  with it (the first ``--warmup-ticks`` hold without features); ticks are answered in order,
  each on the thread that delivered the message completing it, and a tick still waiting when
  a newer one is complete is given up.
- Once the supervisor that started the trial has been off the bus for 300 ms, or no tick was
  answered for the trial's command gap, it commands nothing more: the hand driver holds.

To run another network (PyTorch, say), give :class:`PolicyHost` a ``core`` with ``reset()``
and ``step(x) -> (y, alpha, h)``; see ``blindswitch.model``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

from blindswitch import bus, keys
from blindswitch.messages import HandCommand, PolicyOutput
from blindswitch.model import Model, ModelFileError, Policy
from blindswitch.timing import TICK_NS, is_tick

log = logging.getLogger("blindswitch.policy_host")

#: How long the trial's supervisor may be off the bus before the policy stops commanding.
OWNER_GRACE_S = 0.3
#: Tick states and features kept waiting for their other half.
TICKS_KEPT = 16
#: What this host appends to the model file's id: its results are not the Rust policy's.
HOST_TAG = "+host=python"


class Pending:
    """The ticks of a trial waiting for their other half, oldest first."""

    def __init__(self):
        self.states: deque = deque(maxlen=TICKS_KEPT)
        self.features: deque = deque(maxlen=TICKS_KEPT)
        self.answered: int | None = None
        self.given_up = 0

    def state(self, s):
        if is_tick(s.stamp_ns) and (self.answered is None or s.stamp_ns > self.answered):
            self.states.append(s)

    def feature(self, f):
        if is_tick(f.stamp_ns):
            self.features.append(f)

    def start(self, start_ns: int):
        self.answered = None
        self.states = deque((s for s in self.states if s.stamp_ns >= start_ns), maxlen=TICKS_KEPT)
        self.features = deque((f for f in self.features if f.stamp_ns >= start_ns), maxlen=TICKS_KEPT)

    def stop(self):
        self.states.clear()

    def next(self, warmup_end: int):
        """The newest complete tick (hand, features or None in the warm-up, ticks given up)."""
        stamps = {f.stamp_ns for f in self.features}
        ready = None
        for i in range(len(self.states) - 1, -1, -1):
            s = self.states[i].stamp_ns
            if s < warmup_end or s in stamps:
                ready = i
                break
        if ready is None:
            return None
        for _ in range(ready):
            self.states.popleft()
        hand = self.states.popleft()
        tick = hand.stamp_ns
        features = None
        if tick >= warmup_end:
            features = next(f for f in self.features if f.stamp_ns == tick)
        self.features = deque((f for f in self.features if f.stamp_ns > tick), maxlen=TICKS_KEPT)
        self.answered = tick
        self.given_up += ready
        return hand, features, ready


def trial_lost(since: int, tick: int, silent_ns: int, command_gap_ns: int) -> bool:
    """Whether a tick that comes ``silent_ns`` of wall time after the last answered one means
    the supervisor has aborted the trial (no command for its whole command gap)."""
    return command_gap_ns > 0 and (tick - since >= command_gap_ns or silent_ns >= command_gap_ns)


class PolicyHost:
    """The policy service on a bus session: one model, one trial at a time."""

    def __init__(self, session, rig: str, model: Model, targets: str = "force", warmup_ticks: int = 1, core=None):
        self.rig = rig
        self.policy = Policy(model, targets, core)
        # Another network is another implementation: its results are stored apart too.
        self.model_id = model.file_id + HOST_TAG + (f",core={type(core).__name__}" if core is not None else "")
        self.ack = {"model_id": self.model_id, "model_name": model.name, "variant": model.variant}
        self.warmup_ticks = warmup_ticks
        self.lock = threading.Lock()
        self.running: tuple[int, int] | None = None  # (start_ns, command_gap_ns)
        self.trial: str | None = None
        self.pending = Pending()
        self.answered_at = time.monotonic()
        self.node = bus.Node(session, rig, "policy")
        self.commands = self.node.publisher("hand/command")
        self.outputs = self.node.publisher("policy/output")
        self._owner_timer: threading.Timer | None = None
        self._subs = [
            self.node.subscribe("hand/state", self._on_state, stamps=is_tick),
            self.node.subscribe("tactile/features", self._on_features, stamps=is_tick),
            self.node.serve("policy/start", self._on_start),
            self.node.serve("policy/stop", self._on_stop),
            session.liveliness().declare_subscriber(
                keys.alive_key(rig, "supervisor"), bus.logged(self._on_owner, "the supervisor's token"), history=True
            ),
        ]
        log.info("policy is ready: model %s, %d inputs", self.model_id, model.lstm.inputs)

    def _on_state(self, s):
        with self.lock:
            self.pending.state(s)
            self._answer()

    def _on_features(self, f):
        with self.lock:
            self.pending.feature(f)
            self._answer()

    def _on_start(self, body):
        start_ns, trial_id = int(body["start_ns"]), str(body["trial_id"])
        gap = int(body.get("command_gap_ns", 0))
        log.info("trial %s starts at %d ns", trial_id, start_ns)
        with self.lock:
            self.policy.reset()
            self.running = (start_ns, gap)
            self.trial = trial_id
            self.answered_at = time.monotonic()
            self.pending.start(start_ns)
            self._answer()
        return self.ack

    def _on_stop(self, _body):
        with self.lock:
            self._stop()
        return self.ack

    def _stop(self):
        self.running = None
        self.trial = None
        self.pending.stop()

    def _on_owner(self, sample):
        # The supervisor's token went away: give it the grace to come back (a secured bus was
        # seen to drop a live token for a moment), then stop commanding.
        if sample.kind == zenoh.SampleKind.DELETE:
            timer = threading.Timer(OWNER_GRACE_S, self._owner_gone)
            timer.daemon = True
            self._owner_timer = timer
            timer.start()
        elif self._owner_timer is not None:
            self._owner_timer.cancel()
            self._owner_timer = None

    def _owner_gone(self):
        with self.lock:
            if self.trial is not None:
                log.warning("the supervisor that started trial %s left the bus: no more commands (the hand holds)", self.trial)
                self._stop()

    def _answer(self):
        if self.running is None:
            return
        start_ns, gap = self.running
        warmup_end = start_ns + self.warmup_ticks * TICK_NS
        since = self.pending.answered if self.pending.answered is not None else start_ns
        ready = self.pending.next(warmup_end)
        if ready is None:
            return
        hand, features, given_up = ready
        now = time.monotonic()
        if trial_lost(since, hand.stamp_ns, int((now - self.answered_at) * 1e9), gap):
            log.warning("the policy answered no tick for the supervisor's command gap: the trial is over, no more commands")
            self._stop()
            return
        self.answered_at = now
        if given_up:
            log.warning("%d ticks whose features never came are given up (the encoder runs behind)", given_up)
        tick = hand.stamp_ns
        if features is None:
            self.commands.publish(HandCommand(mode=HandCommand.MODE_HOLD), stamp_ns=tick)
            return
        t0 = time.perf_counter()
        out = self.policy.step(hand.position_rad, hand.torque, features.whole, features.thumb)
        self.node.counters.add_step(time.perf_counter() - t0)
        self.commands.publish(
            HandCommand(mode=HandCommand.MODE_POSITION, target_rad=out.target_rad, effort=out.effort), stamp_ns=tick
        )
        self.outputs.publish(
            PolicyOutput(model_id=self.model_id, predicted=out.predicted, attention=out.attention, hidden=out.hidden),
            stamp_ns=tick,
        )

    def close(self):
        for s in self._subs:
            s.undeclare()
        self.node.close()


def load_core(spec: str, model: Model):
    """The core named by ``FILE.py:CLASS`` or ``MODULE:CLASS``, made for ``model``: anything
    with ``reset()`` and ``step(x) -> (y, alpha, h)`` (python/examples/torch_core.py)."""
    import importlib
    import importlib.util

    where, sep, name = spec.rpartition(":")
    if not sep or not where or not name:
        raise ValueError(f"--core `{spec}`: give FILE.py:CLASS or MODULE:CLASS")
    if where.endswith(".py"):
        loaded = importlib.util.spec_from_file_location(Path(where).stem, where)
        if loaded is None or loaded.loader is None:
            raise ValueError(f"--core `{spec}`: cannot load {where}")
        module = importlib.util.module_from_spec(loaded)
        loaded.loader.exec_module(module)
    else:
        module = importlib.import_module(where)
    core = getattr(module, name)(model)
    for method in ("reset", "step"):
        if not callable(getattr(core, method, None)):
            raise ValueError(f"--core `{spec}`: {name} has no {method}()")
    return core


def _level_of(bs_log: str) -> str:
    """The global level of a ``BS_LOG`` filter (``info,zenoh=error`` -> ``info``)."""
    levels = [d for d in bs_log.split(",") if d and "=" not in d]
    return levels[0] if levels and levels[0].upper() in logging.getLevelNamesMapping() else "info"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m blindswitch.policy_host",
        description="The attention-LSTM policy of a model file, in NumPy, on a rig's bus.",
        epilog="examples:\n"
        "  python -m blindswitch.policy_host --model models/variant-i.safetensors\n"
        "  python -m blindswitch.policy_host --model variant-i.safetensors --connect tls/rig:7447 --tls-dir policy\n"
        "then, on the rig: blindswitch eval --external --protocol deploy/protocols/smoke.toml",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--model", required=True, help="the model file (safetensors with its description)")
    parser.add_argument("--rig-id", default=os.environ.get("BS_RIG_ID", "sim0"), help="the rig's id (default sim0)")
    parser.add_argument(
        "--connect",
        default=os.environ.get("BS_ZENOH_CONNECT", bus.DEFAULT_CONNECT),
        help=f"the hub's endpoint (default {bus.DEFAULT_CONNECT})",
    )
    parser.add_argument(
        "--mode",
        choices=["peer", "client"],
        default=os.environ.get("BS_ZENOH_MODE"),
        help="peer (default on an open bus: straight to the other services, as the Rust policy) "
        "or client (through the hub; always on a secured bus)",
    )
    parser.add_argument("--tls-dir", default=os.environ.get("BS_TLS_DIR"), help="the certificates of a secured bus")
    parser.add_argument("--identity", default="policy", help="the certificate to present (default policy)")
    parser.add_argument("--targets", choices=["force", "position"], default="force", help="predicted torque as effort, or joints only")
    parser.add_argument("--warmup-ticks", type=int, default=1, help="ticks that hold at a trial's start (default 1)")
    parser.add_argument("--float64", action="store_true", help="step the network in float64 instead of the file's float32")
    parser.add_argument(
        "--core",
        help="another network: FILE.py:CLASS or MODULE:CLASS, made with the model (e.g. python/examples/torch_core.py:TorchCore)",
    )
    parser.add_argument("--log-level", default=_level_of(os.environ.get("BS_LOG", "")), help="debug, info, warning (default: BS_LOG's level, else info)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        model = Model(args.model, dtype=np.float64 if args.float64 else np.float32)
        mode = args.mode or ("client" if args.tls_dir else "peer")
        session = bus.open_session(args.connect, args.tls_dir, args.identity if args.tls_dir else None, mode)
    except (ModelFileError, bus.BusError) as e:
        print(f"policy_host: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # zenoh's own errors: an endpoint it cannot reach, a bad certificate
        print(f"policy_host: cannot join the bus at {args.connect}: {e}", file=sys.stderr)
        return 2
    try:
        core = load_core(args.core, model) if args.core else None
    except Exception as e:  # the user's own module: whatever it raised, said in one line
        print(f"policy_host: {e}", file=sys.stderr)
        return 2
    host = PolicyHost(session, args.rig_id, model, args.targets, args.warmup_ticks, core)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    log.info("stopping: %s", host.node.counters.snapshot(host.commands.published + host.outputs.published))
    host.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
