"""Checks Live Link Face packets that `adamesh` really sent. Run by tests/livelink.rs:
`python livelink_check.py CAPTURE.json` with {"packets": [hex, ...], "expect": {...}}.

Two decoders, neither written by the sender:
- `decode_unreal` follows Unreal Engine's receiver, FAppleARKitLiveLinkRemoteListener::Tick in
  Engine/Plugins/Runtime/AR/AppleAR/AppleARKitFaceSupport/Source/AppleARKitFaceSupport/Private/
  AppleARKitLiveLinkSource.cpp (BLEND_SHAPE_PACKET_VER 6): FNboSerializeFromBuffer, network byte order;
  uint8 version, FName DeviceId and FName SubjectName (each an FString: int32 byte count + UTF-8 bytes),
  FQualifiedFrameTime (int32 frame, float subframe, int32 rate numerator, int32 rate denominator),
  uint8 BlendShapeCount == EARFaceBlendShape::MAX (61), then that many floats.
- PyLiveLinkFace 0.1 (PyPI `pylivelinkface`). It reads the header differently from Unreal (a 4-byte
  little-endian version, then a 37-byte "$"-prefixed uuid): the same bytes only because Unreal's uint8 6 is
  followed by the big-endian length 0x00000024 = 36 ('$'), i.e. only for a 36-character device id. So it is a
  cross-check here, not the reference.

expect: {"subject": str, "fps": [num, den], "frames": [{"index": int, "values": {name: float}}, ...]}
values are checked by EARFaceBlendShape name (HeadYaw is the head yaw in degrees / 180, see
AppleARKitFaceMeshConversion.h ToBlendShapeMap).
"""

import json
import re
import struct
import sys

from pylivelinkface import FaceBlendShape, PyLiveLinkFace

# EARFaceBlendShape order (Unreal ARTrackable.h; the same as pylivelinkface.FaceBlendShape).
UNREAL = [
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft", "EyeSquintLeft",
    "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight", "JawForward", "JawLeft", "JawRight", "JawOpen", "MouthClose",
    "MouthFunnel", "MouthPucker", "MouthLeft", "MouthRight", "MouthSmileLeft", "MouthSmileRight",
    "MouthFrownLeft", "MouthFrownRight", "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft",
    "MouthStretchRight", "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper",
    "MouthPressLeft", "MouthPressRight", "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft",
    "MouthUpperUpRight", "BrowDownLeft", "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft",
    "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft", "CheekSquintRight", "NoseSneerLeft",
    "NoseSneerRight", "TongueOut", "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch",
    "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
]
UUID = re.compile(r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$")


def fail(msg):
    print(f"livelink_check: {msg}", file=sys.stderr)
    sys.exit(1)


class Reader:
    def __init__(self, b):
        self.b, self.at = b, 0

    def take(self, fmt):
        n = struct.calcsize(fmt)
        if self.at + n > len(self.b):
            fail(f"packet overflow at byte {self.at} reading {fmt}")
        v = struct.unpack_from(fmt, self.b, self.at)
        self.at += n
        return v

    def fstring(self):
        (n,) = self.take(">i")
        if n < 0 or self.at + n > len(self.b):
            fail(f"string length {n} at byte {self.at - 4} overflows the packet")
        s = self.b[self.at:self.at + n].decode("utf-8")
        self.at += n
        return s


def decode_unreal(b):
    r = Reader(b)
    (version,) = r.take(">B")
    if version != 6:
        fail(f"packet version {version}, Unreal's listener drops all but 6")
    device = r.fstring()
    subject = r.fstring()
    frame, subframe, num, den = r.take(">ifii")
    (count,) = r.take(">B")
    if count != 61:
        fail(f"blendshape count {count}, Unreal's listener drops all but 61")
    values = r.take(f">{count}f")
    if r.at != len(b):
        fail(f"{len(b) - r.at} bytes after the values")
    return {"device": device, "subject": subject, "frame": frame, "subframe": subframe, "rate": [num, den],
            "values": dict(zip(UNREAL, values))}


def main():
    capture = json.load(open(sys.argv[1]))
    expect = capture["expect"]
    packets = [bytes.fromhex(h) for h in capture["packets"]]
    if len(packets) != len(expect["frames"]):
        fail(f"{len(packets)} packets for {len(expect['frames'])} frames")
    devices = set()
    for n, (b, want) in enumerate(zip(packets, expect["frames"])):
        u = decode_unreal(b)
        if not UUID.match(u["device"]):
            fail(f"packet {n}: device id {u['device']!r} is not a 36-character UUID")
        devices.add(u["device"])
        if u["subject"] != expect["subject"]:
            fail(f"packet {n}: subject {u['subject']!r} != {expect['subject']!r}")
        if u["frame"] != want["index"] or u["subframe"] != 0.0 or u["rate"] != expect["fps"]:
            fail(f"packet {n}: frame time {u['frame']} {u['subframe']} {u['rate']}")
        for name, v in u["values"].items():
            w = want["values"].get(name, 0.0)
            if abs(v - w) > 1e-6:
                fail(f"packet {n}: {name} = {v}, want {w}")
            limit = 1.0
            if not -limit <= v <= limit:
                fail(f"packet {n}: {name} = {v} outside [-1, 1]")
        ok, face = PyLiveLinkFace.decode(b)
        if not ok:
            fail(f"packet {n}: pylivelinkface finds no face")
        if face.name != u["subject"] or face.uuid != "$" + u["device"] or face._frames != u["frame"]:
            fail(f"packet {n}: pylivelinkface reads {face.name!r} {face.uuid!r} {face._frames}")
        if face.fps != u["rate"][0] or face._denominator != u["rate"][1]:
            fail(f"packet {n}: pylivelinkface rate {face.fps}/{face._denominator}")
        for shape in FaceBlendShape:
            if abs(face.get_blendshape(shape) - u["values"][shape.name]) > 1e-9:
                fail(f"packet {n}: pylivelinkface {shape.name} = {face.get_blendshape(shape)}")
    if len(devices) != 1:
        fail(f"device ids change between packets: {devices}")
    print(json.dumps({"packets": len(packets), "device": devices.pop()}))


if __name__ == "__main__":
    main()
