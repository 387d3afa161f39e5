"""The Python side of the contract against the Rust side: keys, codec, model."""

import json
import os
import subprocess
import unittest
from pathlib import Path

import numpy as np

from blindswitch import cdr, keys, messages
from blindswitch.messages import HandCommand, HandState, PolicyOutput, TactileFeatures, TactileFrame

REPO = Path(__file__).resolve().parents[2]


def blindswitch_bin() -> str:
    return os.environ.get("BLINDSWITCH_BIN", str(REPO / "target" / "debug" / "blindswitch"))


class Keys(unittest.TestCase):
    def test_every_key_is_the_rust_sides(self):
        out = subprocess.run(
            [blindswitch_bin(), "--rig-id", "lab-3", "topic", "list", "--json"],
            check=True, capture_output=True, text=True, cwd=REPO,
        ).stdout
        rust = json.loads(out)
        rig = rust["rig"]
        self.assertEqual(rig, "lab-3")
        self.assertEqual(keys.rig_all(rig), rust["all"])
        self.assertEqual(keys.alive_selector(rig), rust["alive_selector"])
        self.assertEqual(
            {t["path"]: (t["key"], t["type"]) for t in rust["topics"]},
            {p: (keys.topic_key(rig, p), cdr.TYPE_PREFIX + ty) for p, ty in keys.TOPICS.items()},
        )
        self.assertEqual(
            {q["path"]: (q["key"], q["tree"]) for q in rust["queries"]},
            {q: (keys.query_key(rig, q), keys.query_tree(rig, q)) for q in keys.QUERIES},
        )
        self.assertEqual(
            {s["name"]: (s["alive"], s["stats"]) for s in rust["services"]},
            {s: (keys.alive_key(rig, s), keys.stats_key(rig, s)) for s in keys.SERVICES},
        )

    def test_names_are_one_key_chunk(self):
        for ok in ["sim0", "lab_3-b", "a" * 64]:
            self.assertEqual(keys.check_chunk("rig id", ok), ok)
        for bad in ["", "Sim0", "a/b", "a*", "a" * 65, "rig 0"]:
            with self.assertRaises(keys.NameError_, msg=bad):
                keys.topic_key(bad, "hand/state")
        with self.assertRaisesRegex(KeyError, "hand/stat.*not a topic"):
            keys.topic_key("sim0", "hand/stat")

    def test_the_declared_type_of_an_encoding(self):
        self.assertEqual(keys.declared_type("application/cdr;blindswitch_msgs/msg/HandState"), "blindswitch_msgs/msg/HandState")
        self.assertIsNone(keys.declared_type("application/cdr;"))
        self.assertIsNone(keys.declared_type("application/cdr"))


class Codec(unittest.TestCase):
    def test_the_package_has_every_definition_of_the_contract(self):
        ours = {p.name for p in (REPO / "python" / "blindswitch" / "msg").glob("*.msg")}
        theirs = {p.name for p in (REPO / "schemas" / "msg").glob("*.msg")}
        self.assertEqual(ours, theirs)
        self.assertEqual(set(messages.BY_TYPE_NAME), {cdr.TYPE_PREFIX + n[:-4] for n in theirs})

    def test_a_hand_state_has_the_ros2_layout(self):
        h = HandState(stamp_ns=5, seq=2, source="sim0/hand", position_rad=np.arange(16) * 0.1)
        b = h.encode()
        # header, u64, u32, string (len 10 incl. NUL) padded to 8, then 3 x 16 float64
        self.assertEqual(b[:4], b"\x00\x01\x00\x00")
        self.assertEqual(len(b), 4 + 32 + 3 * 128)
        back = HandState.decode(b)
        self.assertEqual((back.stamp_ns, back.seq, back.source), (5, 2, "sim0/hand"))
        np.testing.assert_array_equal(back.position_rad, h.position_rad)

    def test_every_type_round_trips(self):
        for cls in messages.BY_TYPE_NAME.values():
            values = {}
            for f in cls.FIELDS:
                if f.primitive == "string":
                    values[f.name] = "é-" + f.name if f.length is None else ["x"] * max(f.length, 2)
                elif f.length is not None and f.primitive != "bool":
                    values[f.name] = np.arange(max(f.length, 3)) % 7
            m = cls(**values)
            back = cls.decode(m.encode())
            self.assertEqual(json.dumps(back.to_dict(), sort_keys=True, default=str), json.dumps(m.to_dict(), sort_keys=True, default=str))

    def test_bad_payloads_are_errors_naming_the_field(self):
        frame = TactileFrame(raw=np.full(1104, 33000)).encode()
        with self.assertRaisesRegex(cdr.DecodeError, "inside field `raw`"):
            TactileFrame.decode(frame[:-2])
        with self.assertRaisesRegex(cdr.DecodeError, "left over"):
            TactileFrame.decode(frame + b"\x00" * 8)
        TactileFrame.decode(frame + b"\x00" * 3)  # ROS 2's alignment padding
        with self.assertRaisesRegex(cdr.DecodeError, "not little-endian"):
            TactileFrame.decode(b"\x01\x00" + frame[2:])
        for n in range(len(HandCommand().encode())):
            with self.assertRaises(cdr.DecodeError):
                HandCommand.decode(HandCommand().encode()[:n])
        with self.assertRaisesRegex(ValueError, "has 3 values, the type has 16"):
            HandCommand(target_rad=[0.0, 1.0, 2.0]).encode()

    def test_constants_come_from_the_definitions(self):
        self.assertEqual((HandCommand.MODE_POSITION, HandCommand.MODE_HOLD, HandCommand.MODE_RELAX), (0, 1, 2))
        self.assertEqual(len(PolicyOutput().attention), 4)
        self.assertEqual(TactileFeatures().whole.dtype, np.float32)


if __name__ == "__main__":
    unittest.main()
