"""The demonstrations as a LeRobot dataset (format v3.0), written by LeRobot's own writer.

    pip install lerobot ./python
    python -m blindswitch.lerobot --demos demos --out lerobot/flip-cap

Every kept demonstration of a ``blindswitch collect`` folder (its MCAP recording and JSON
sidecar) becomes an episode at the policy's 10 Hz, one frame per tick from the teacher's first
command to its last:

- ``observation.state``: the 16 joint positions, rad (``HandState.position_rad``);
- ``observation.effort``: the 16 applied torques, normalised firmware units (``HandState.torque``);
- ``observation.tactile``: the skin's 368 taxels x 3 axes, raw counts (``TactileFrame.raw``);
- ``observation.subtask``: the teacher's sub-task (0 grasp, 1 open, 2 retract, 3 slide, 4 done);
- ``action``: the commanded joint targets, rad (the teacher's ``HandCommand.target_rad``);
- ``observation.action_effort``: the command's feed-forward torque.

The task is one instruction for every episode; which bottle, where it started and whether the
cap opened are in ``meta/blindswitch.json``, episode by episode, with the sub-task timeline.
The files are LeRobot's (``LeRobotDataset.create``, ``add_frame``, ``save_episode``,
``finalize``), so its loader, its visualiser and the Hub read them as they read any.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from blindswitch.replay import read_topics
from blindswitch.timing import TICK_NS

#: The instruction of every episode.
TASK = "Open the flip-top cap of the bottle by touch, sliding the bottle until it can be opened"
#: The policy's rate, and the frames' (one per tick).
FPS = 10
FINGERS = ("index", "middle", "ring", "thumb")
JOINT_NAMES = [f"{finger}_{j}" for finger in FINGERS for j in range(4)]


def features() -> dict:
    """The dataset's features, as ``LeRobotDataset.create`` takes them."""
    vec = lambda n, names: {"dtype": "float32", "shape": (n,), "names": names}  # noqa: E731
    return {
        "observation.state": vec(16, JOINT_NAMES),
        "observation.effort": vec(16, JOINT_NAMES),
        "observation.tactile": vec(1104, [f"taxel{t}_{a}" for t in range(368) for a in "xyz"]),
        "observation.subtask": {"dtype": "int64", "shape": (1,), "names": ["subtask"]},
        "observation.action_effort": vec(16, JOINT_NAMES),
        "action": vec(16, JOINT_NAMES),
    }


def episode_frames(recording: Path, start_ns: int, end_ns: int) -> list[dict]:
    """The frames of one demonstration: every tick from ``start_ns`` to ``end_ns``."""
    topics = read_topics(recording, ["hand/state", "tactile/raw", "hand/command", "teacher/state"])
    frames = []
    for tick in range(start_ns, end_ns + 1, TICK_NS):
        state, frame = topics["hand/state"].get(tick), topics["tactile/raw"].get(tick)
        command, teacher = topics["hand/command"].get(tick), topics["teacher/state"].get(tick)
        missing = [n for n, m in [("hand/state", state), ("tactile/raw", frame), ("hand/command", command), ("teacher/state", teacher)] if m is None]
        if missing:
            raise ValueError(f"{recording}: tick {tick} has no {', '.join(missing)}")
        frames.append(
            {
                "observation.state": state.position_rad.astype(np.float32),
                "observation.effort": state.torque.astype(np.float32),
                "observation.tactile": frame.raw.astype(np.float32),
                "observation.subtask": np.array([teacher.subtask], dtype=np.int64),
                "observation.action_effort": command.effort.astype(np.float32),
                "action": command.target_rad.astype(np.float32),
                "task": TASK,
            }
        )
    return frames


def export(demos: Path, out: Path, repo_id: str) -> dict:
    """Writes the kept demonstrations of ``demos`` as a LeRobot dataset at ``out``."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as e:
        raise SystemExit(f"blindswitch.lerobot needs LeRobot (`pip install lerobot`): {e}") from None
    sidecars = sorted(p for p in demos.glob("*.json") if p.name != "collection.json")
    kept = []
    for p in sidecars:
        meta = json.loads(p.read_text())
        if meta.get("kept", True) and (demos / meta["recording"]).exists():
            kept.append(meta)
    if not kept:
        raise SystemExit(f"{demos}: no kept demonstrations (a `blindswitch collect` folder has NNN-*.mcap with .json beside)")
    if out.exists():
        raise SystemExit(f"{out} exists: LeRobot writes a new dataset; remove it or name another --out")
    ds = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=features(), root=out, robot_type="allegro_hand_v4_uskin", use_videos=False)
    episodes = []
    for index, meta in enumerate(kept):
        frames = episode_frames(demos / meta["recording"], meta["start_ns"], meta["end_ns"])
        for f in frames:
            ds.add_frame(f)
        ds.save_episode()
        episodes.append({"episode_index": index, "frames": len(frames), **{k: meta[k] for k in ("recording", "object", "trained", "initial_offset_m", "seed", "repetition", "opened", "attempts", "slides", "timeline", "software") if k in meta}})
        print(f"episode {index}: {meta['recording']} ({meta['object']}, {meta['initial_offset_m'] * 1000:+.1f} mm), {len(frames)} frames", flush=True)
    ds.finalize()
    summary = {"source": str(demos), "task": TASK, "fps": FPS, "episodes": episodes}
    (out / "meta" / "blindswitch.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m blindswitch.lerobot", description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", type=Path, default=Path("demos"), help="a `blindswitch collect` folder (default demos)")
    parser.add_argument("--out", type=Path, required=True, help="the new dataset's folder")
    parser.add_argument("--repo-id", default="blindswitch/flip-cap", help="the dataset's Hub id (default blindswitch/flip-cap)")
    args = parser.parse_args(argv)
    summary = export(args.demos, args.out, args.repo_id)
    frames = sum(e["frames"] for e in summary["episodes"])
    print(f"{args.out}: {len(summary['episodes'])} episodes, {frames} frames at {FPS} Hz (LeRobot v3.0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
