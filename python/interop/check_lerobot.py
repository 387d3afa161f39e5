"""LeRobot's own loader on an exported dataset: its summary, and frames checked against the
recordings they came from (``make test-interop``).

    python python/interop/check_lerobot.py DEMOS_DIR LEROBOT_DIR
"""

import json
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from blindswitch.replay import read_topics
from blindswitch.timing import TICK_NS

demos, root = Path(sys.argv[1]), Path(sys.argv[2])
ds = LeRobotDataset("blindswitch/flip-cap", root=root)
print(ds)
meta = json.loads((root / "meta" / "blindswitch.json").read_text())
assert ds.num_episodes == len(meta["episodes"]), (ds.num_episodes, meta)
assert ds.num_frames == sum(e["frames"] for e in meta["episodes"]), ds.num_frames
assert ds.fps == 10

# Each episode's first, middle and last frame hold what the recording holds at that tick.
index = 0
for e in meta["episodes"]:
    side = json.loads((demos / e["recording"].replace(".mcap", ".json")).read_text())
    topics = read_topics(demos / e["recording"], ["hand/state", "tactile/raw", "hand/command", "teacher/state"])
    for k in (0, e["frames"] // 2, e["frames"] - 1):
        item = ds[index + k]
        tick = side["start_ns"] + k * TICK_NS
        assert int(item["episode_index"]) == e["episode_index"] and int(item["frame_index"]) == k
        np.testing.assert_array_equal(item["observation.state"].numpy(), topics["hand/state"][tick].position_rad.astype(np.float32))
        np.testing.assert_array_equal(item["observation.tactile"].numpy(), topics["tactile/raw"][tick].raw.astype(np.float32))
        np.testing.assert_array_equal(item["action"].numpy(), topics["hand/command"][tick].target_rad.astype(np.float32))
        assert int(item["observation.subtask"]) == topics["teacher/state"][tick].subtask
        assert abs(float(item["timestamp"]) - k / 10) < 1e-6
    index += e["frames"]
stats = ds.meta.stats["observation.state"]
assert np.all(stats["min"] <= stats["mean"]) and np.all(stats["mean"] <= stats["max"]), stats
print(f"checked: {ds.num_episodes} episodes, {ds.num_frames} frames; state, tactile, action, sub-task and time equal the recordings'")
