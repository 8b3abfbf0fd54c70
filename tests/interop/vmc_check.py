"""Checks VMC datagrams that `adamesh` really sent, decoded with python-osc (a decoder this project did not
write). Run by tests/vmc.rs: `python vmc_check.py CAPTURE.json`, where the capture holds
{"datagrams": [hex, ...], "expect": {...}}. Exits 1 with a message on the first failed check and prints a
JSON summary of what it decoded otherwise.

expect:
  names: "arkit" | "vrm0" | "vrm1" | "both"   which Blend/Val names every frame must carry, exactly
  head_position: [x, y, z] | null             the Head bone's position (null: a rotation-only message)
  neck: bool                                  a Neck bone before the Head
  turns: [[axis, degrees], ...]               optional, one per frame in order: the pose the frame was made
                                              from (axis yaw|pitch|roll|none, our avatar's convention), checked
                                              against the Unity rotation a VRM head needs (see below)
"""

import json
import math
import sys

from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage

MAX_DATAGRAM = 1400

ARKIT = [
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft", "EyeSquintLeft",
    "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight", "JawForward", "JawRight", "JawLeft", "JawOpen", "MouthClose",
    "MouthFunnel", "MouthPucker", "MouthRight", "MouthLeft", "MouthSmileLeft", "MouthSmileRight",
    "MouthFrownLeft", "MouthFrownRight", "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft",
    "MouthStretchRight", "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper",
    "MouthPressLeft", "MouthPressRight", "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft",
    "MouthUpperUpRight", "BrowDownLeft", "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft",
    "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft", "CheekSquintRight", "NoseSneerLeft",
    "NoseSneerRight", "TongueOut",
]
# VRM 0.x BlendShapePreset clip names and VRM 1.0 expression preset names (vrm-c specifications).
VRM0 = ["A", "I", "U", "E", "O", "Blink", "Blink_L", "Blink_R"]
VRM1 = ["aa", "ih", "ou", "ee", "oh", "blink", "blinkLeft", "blinkRight"]
NAMES = {"arkit": ARKIT, "vrm0": VRM0, "vrm1": VRM1, "both": ARKIT + VRM0}


def fail(msg):
    print(f"vmc_check: {msg}", file=sys.stderr)
    sys.exit(1)


def messages(content):
    """The messages of a bundle, in order (nested bundles flattened)."""
    for c in content:
        if isinstance(c, OscMessage):
            yield c
        else:
            yield from messages(c)


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def rotate(q, v):
    """v rotated by the unit quaternion q (x, y, z, w): the same formula Unity's Quaternion * Vector3 uses."""
    x, y, z, w = qmul(qmul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def close(a, b, tol=1e-4):
    return all(abs(p - q) <= tol for p, q in zip(a, b))


def expected_turn(axis, deg):
    """What a VRM head in Unity must do for a pure turn of our avatar's head (derived here, independently of
    the sender). Unity humanoid: +Z forward (out of the face), +Y up, +X the character's right.
    Our avatar: +z out of the face, +y up, +x the character's left; +yaw turns the face towards +x (the
    character's left), +pitch turns it down (-y), +roll moves the top of the head towards -x (the character's
    right). Returns (vector, where it must go) pairs in Unity coordinates."""
    t = math.radians(deg)
    s, c = math.sin(t), math.cos(t)
    if axis == "yaw":  # the face turns towards the character's left, Unity -X; up stays up
        return [((0, 0, 1), (-s, 0, c)), ((0, 1, 0), (0, 1, 0))]
    if axis == "pitch":  # the face turns down, Unity -Y; the character's right stays
        return [((0, 0, 1), (0, -s, c)), ((1, 0, 0), (1, 0, 0))]
    if axis == "roll":  # the top of the head goes towards the character's right, Unity +X; forward stays
        return [((0, 1, 0), (s, c, 0)), ((0, 0, 1), (0, 0, 1))]
    return [((0, 0, 1), (0, 0, 1)), ((0, 1, 0), (0, 1, 0))]


def main():
    capture = json.load(open(sys.argv[1]))
    expect = capture["expect"]
    want_names = NAMES[expect["names"]]
    frames, current = [], None
    sizes = []
    for i, h in enumerate(capture["datagrams"]):
        d = bytes.fromhex(h)
        sizes.append(len(d))
        if len(d) > MAX_DATAGRAM:
            fail(f"datagram {i} is {len(d)} bytes, over {MAX_DATAGRAM}")
        if not OscBundle.dgram_is_bundle(d):
            fail(f"datagram {i} is not an OSC bundle")
        for m in messages(OscBundle(d)):
            if m.address == "/VMC/Ext/OK":
                if current is not None:
                    fail(f"a frame started before the previous one's Blend/Apply (datagram {i})")
                current = []
            if current is None:
                fail(f"{m.address} outside a frame (datagram {i})")
            current.append((m.address, list(m.params)))
            if m.address == "/VMC/Ext/Blend/Apply":
                frames.append(current)
                current = None
    if current is not None:
        frames.append(current)  # a frame cut off at the end of the capture: checked below, so it fails
    if not frames:
        fail("no frame decoded")
    for n, f in enumerate(frames):
        addrs = [a for a, _ in f]
        if addrs[0] != "/VMC/Ext/OK" or f[0][1] != [1]:
            fail(f"frame {n} does not start with /VMC/Ext/OK 1")
        if addrs[1] != "/VMC/Ext/T":
            fail(f"frame {n}: /VMC/Ext/T is not second")
        if addrs[-1] != "/VMC/Ext/Blend/Apply" or addrs.count("/VMC/Ext/Blend/Apply") != 1:
            fail(f"frame {n}: Blend/Apply is not last, once")
        names = [p[0] for a, p in f if a == "/VMC/Ext/Blend/Val"]
        if names != want_names:
            fail(f"frame {n}: Blend/Val names {names} != {want_names}")
        for a, p in f:
            if a == "/VMC/Ext/Blend/Val" and not (isinstance(p[1], float) and 0.0 <= p[1] <= 1.0):
                fail(f"frame {n}: {p[0]} = {p[1]!r} is not a weight")
        bones = [(p[0], p[1:]) for a, p in f if a == "/VMC/Ext/Bone/Pos"]
        want_bones = ["Neck", "Head"] if expect["neck"] else ["Head"]
        if [b for b, _ in bones] != want_bones:
            fail(f"frame {n}: bones {[b for b, _ in bones]} != {want_bones}")
        head = dict(bones)["Head"]
        pos = expect["head_position"]
        if pos is None:
            if len(head) != 4:
                fail(f"frame {n}: Head has {len(head)} values, want the quaternion alone")
            hq = tuple(head)
        else:
            if len(head) != 7 or not close(head[:3], pos, 1e-6):
                fail(f"frame {n}: Head position {head[:3]} != {pos}")
            if close(head[:3], (0, 0, 0), 1e-9):
                fail(f"frame {n}: Head sent at the origin")
            hq = tuple(head[3:])
        total = hq
        if expect["neck"]:
            nq = tuple(dict(bones)["Neck"][-4:])
            total = qmul(nq, hq)  # the Head is the Neck's child: its world turn is neck * head
        if abs(math.sqrt(sum(c * c for c in total)) - 1.0) > 1e-4:
            fail(f"frame {n}: head rotation {total} is not a unit quaternion")
        turns = expect.get("turns")
        if turns:
            axis, deg = turns[n]
            for v, want in expected_turn(axis, deg):
                got = rotate(total, v)
                if not close(got, want):
                    fail(f"frame {n} ({axis} {deg}): Unity {v} -> {got}, a VRM head needs {want}")
    if expect.get("turns") and len(frames) != len(expect["turns"]):
        fail(f"{len(frames)} frames decoded, {len(expect['turns'])} sent")
    print(json.dumps({"frames": len(frames), "datagrams": len(sizes), "max_datagram": max(sizes)}))


if __name__ == "__main__":
    main()
