#!/usr/bin/env python3
"""The small rig of the end-to-end shell and Python tests: 4 turntable angles x 2 cameras of
64 x 48 pixels, 4 lamps on one arm angle, 1 spp, one held-out view, true cameras (no
calibration session). Usage: tiny_rig.py RIG_IN RIG_OUT (RIG_IN: a default rig to start from)."""
import json
import sys


def tiny_rig(rig):
    rig = dict(rig)
    rig.pop("calibration_target", None)
    rig["turntable"]["angles_deg"] = [0, 90, 180, 270]
    rig["cameras"]["elevations_deg"] = [20, 50]
    rig["cameras"]["intrinsics"] = {"width": 64, "height": 48, "fx": 170, "fy": 170, "cx": 31.5, "cy": 23.5}
    rig["lamps"]["arm_angles_deg"] = [45]
    rig["lamps"]["elevations_deg"] = [10, 30, 50, 70]
    rig["lamps"]["intensity_W_per_sr"] = [0.36] * 4
    rig["held_out"] = [{"turntable": 1, "camera": 1}]
    rig["render"]["spp"] = 1
    return rig


def write_tiny_rig(src, dst):
    with open(src) as f:
        rig = tiny_rig(json.load(f))
    with open(dst, "w") as f:
        json.dump(rig, f, indent=2)
    return dst


if __name__ == "__main__":
    write_tiny_rig(sys.argv[1], sys.argv[2])
