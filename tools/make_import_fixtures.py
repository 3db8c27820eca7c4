"""Writes the tiny estimator outputs that crates/avatargen/tests/import.rs imports.

Run once (needs numpy and joblib; the outputs are committed):
    python tools/make_import_fixtures.py crates/avatargen/tests/fixtures/import

Each file is laid out as the tool itself saves it (see the module docs of
crates/avatargen/src/labelling/import/): PARE's per-image joblib pickle, ROMP's
np.savez(results=dict), 4D-Humans/PHALP's joblib.dump(..., compress=3). The body is the
one the test poses: the axis-angles below, stored as rotation matrices where the tool
stores matrices.
"""
import math
import os
import sys

import joblib
import numpy as np


def rodrigues(a):
    a = np.asarray(a, dtype=np.float64)
    theta = np.linalg.norm(a)
    if theta < 1e-12:
        return np.eye(3)
    k = a / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K


# The body every fixture holds (the test repeats these numbers).
ORIENT = [2.9, 0.3, -0.2]
BODY_POSE = [0.1 * math.sin(k + 1) for k in range(69)]
BETAS = [0.5, -0.3] + [0.0] * 8


def pose_matrices():
    aa = [ORIENT] + [BODY_POSE[3 * j:3 * j + 3] for j in range(23)]
    return np.stack([rodrigues(a) for a in aa]).astype(np.float32)


def main(out):
    os.makedirs(os.path.join(out, "pare_results"), exist_ok=True)
    os.makedirs(os.path.join(out, "pare_bad"), exist_ok=True)
    os.makedirs(os.path.join(out, "romp"), exist_ok=True)
    mats = pose_matrices()
    pare = {
        "pred_cam": np.array([[0.9, 0.05, 0.2]], dtype=np.float32),
        "pred_pose": mats[None],
        "pred_shape": np.array([BETAS], dtype=np.float32),
        "pred_cam_t": np.array([[0.05, 0.2, 2 * 5000 / (224 * 0.9)]], dtype=np.float32),
        "smpl_vertices": np.zeros((1, 5, 3), dtype=np.float32),
        "bboxes": np.array([[300.0, 260.0, 400.0, 400.0]]),
    }
    joblib.dump(pare, os.path.join(out, "pare_results", "img_a.pkl"))
    bad = dict(pare)
    del bad["pred_shape"]
    joblib.dump(bad, os.path.join(out, "pare_bad", "img_a.pkl"))

    romp = {
        "cam": np.array([[0.6, 0.1, -0.05]], dtype=np.float32),
        "global_orient": np.array([ORIENT], dtype=np.float32),
        "body_pose": np.array([BODY_POSE], dtype=np.float32),
        "smpl_thetas": np.array([ORIENT + BODY_POSE], dtype=np.float32),
        "smpl_betas": np.array([BETAS], dtype=np.float32),
        "cam_trans": np.array([[0.3, 0.4, 4.5]], dtype=np.float32),
        "center_confs": np.array([0.8], dtype=np.float32),
    }
    np.savez(os.path.join(out, "romp", "img_b.npz"), results=romp)

    smpl = {"global_orient": mats[None, 0], "body_pose": mats[1:], "betas": np.array(BETAS, dtype=np.float32)}
    small = {"global_orient": mats[None, 0], "body_pose": mats[1:], "betas": np.zeros(10, dtype=np.float32)}
    frame = {
        "time": 0,
        "shot": 0,
        "frame_path": "/data/frames/img_c.jpg",
        "tid": [1, 2],
        "tracked_ids": [1],
        "tracked_time": [0, 3],
        "bbox": [np.array([100.0, 50.0, 200.0, 380.0]), np.array([10.0, 10.0, 500.0, 500.0])],
        "size": [[480, 640], [480, 640]],
        "img_name": ["img_c.jpg", "img_c.jpg"],
        "conf": [np.float32(0.9), np.float32(0.7)],
        "mask": [{"size": [480, 640], "counts": b"abc"}, {"size": [480, 640], "counts": b"de"}],
        "smpl": [smpl, small],
        "camera": [np.array([0.1, 0.2, 20.0], dtype=np.float32), np.array([0.0, 0.0, 30.0], dtype=np.float32)],
    }
    missing = dict(frame, frame_path="/data/frames/img_missing.jpg")
    joblib.dump(
        {"/data/frames/img_c.jpg": frame, "/data/frames/img_missing.jpg": missing},
        os.path.join(out, "phalp.pkl"),
        compress=3,
    )


if __name__ == "__main__":
    main(sys.argv[1])
