"""The OpenPose BODY_25 skeleton: joint names, bones and body-part groups."""
from __future__ import annotations

JOINTS: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist",
    "MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye",
    "REar", "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)
N_JOINTS = len(JOINTS)
INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINTS)}
# Each joint's mirror-image counterpart (left for right): seen in a mirror, a person's right wrist
# is where a left wrist would be.
MIRROR: tuple[int, ...] = tuple(INDEX[{"R": "L", "L": "R"}[n[0]] + n[1:]] if n[0] in "RL" else i
                                for i, n in enumerate(JOINTS))

# Pairs of joint indices drawn as bones (OpenPose's BODY_25 limb list).
BONES: tuple[tuple[int, int], ...] = (
    (1, 8), (1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7), (8, 9), (9, 10), (10, 11),
    (8, 12), (12, 13), (13, 14), (1, 0), (0, 15), (15, 17), (0, 16), (16, 18),
    (14, 19), (19, 20), (14, 21), (11, 22), (22, 23), (11, 24),
)

# Body-part groups used to name a rep's dominant issue.
GROUPS: dict[str, tuple[str, ...]] = {
    "arms": ("RElbow", "RWrist", "LElbow", "LWrist"),
    "head": ("Nose", "REye", "LEye", "REar", "LEar"),
    "legs": ("RKnee", "LKnee", "RHip", "LHip", "MidHip"),
    "upper body": ("Neck", "RShoulder", "LShoulder"),
    "feet": ("RAnkle", "LAnkle", "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel"),
}

# Joints that do not move in a squat: a stable anchor to align a performance to the reference.
FEET: tuple[int, ...] = tuple(INDEX[n] for n in GROUPS["feet"])
# The lower body (hips, knees, feet) moves symmetrically in a frontal squat: its in-image rotation
# about the feet is the camera's roll, not the person's upper-body tilt.
LOWER_BODY: tuple[int, ...] = tuple(INDEX[n] for n in ("MidHip", "RHip", "LHip", "RKnee", "LKnee")) + FEET
