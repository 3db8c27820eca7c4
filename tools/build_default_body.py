#!/usr/bin/env python3
"""Build avatargen's free default body model (an SMPL-format .npz) from the `anny` package.

    .venv-tools/bin/python tools/build_default_body.py --out assets/body/default_body.npz

Source: anny 0.6.2 (code Apache-2.0, NAVER Corporation; data CC0, MakeHuman / MPFB2 /
Data Collection AB), its `game_engine` rig and its `anny-noeyes-notongue` topology. Only
anny's own MakeHuman topology is used: never the SMPL / SMPL-X topologies, `models/smpl.py`
or the `anny[smpl]` extra, and nothing here downloads anything.

What it does (all in float64, written as float32):
  1. Samples adult phenotypes with a fixed seed from anny's own calibrated population model
     (`anny.shape_distribution.SimpleShapeDistribution`): morphological age uniform in
     [18, 65] years, gender uniform in [0, 1], height / weight / muscle / proportions drawn
     from anny's age- and gender-conditional Beta distributions.
  2. Puts every sampled body in a T-pose: MPFB2's `poses/game_engine_fk/t-pose.json`
     (Blender pose-bone XYZ Euler angles in bone-local frames), then, per body, the smallest
     world rotation of each upper arm and of each forearm that makes shoulder->elbow and
     elbow->wrist point exactly along +X (left) / -X (right): arms horizontal and straight
     for every sample, hence for every point of the linear shape space.
  3. Converts to SMPL's frame (Y up, faces +Z, metres; smpl = C^T anny with
     C = [[1,0,0],[0,0,-1],[0,1,0]]) and translates each body so that its pelvis joint is at
     the origin (so j_template[0] = 0 and the pelvis does not move with shape).
  4. PCA of the T-posed vertices: `v_template` is the mean, `shapedirs[..., k]` is the k-th
     principal direction times its standard deviation (beta_k has unit variance over the
     samples). Signs: +beta_0 makes the body taller, every other +beta_k makes it bigger
     (larger volume).
  5. Joints (SMPL's 24, from game_engine bone heads): `j_template` / `j_shapedirs` are the
     least-squares linear map beta -> joints over the samples (with whitened betas it is the
     covariance of joints and betas, i.e. the joints' part of the same principal directions).
     No `J_regressor`: anny's bone heads are means of helper vertices that the body topology
     drops, so no local vertex regressor is exact (the script measures this).
  6. Skinning weights: anny's 53 game_engine bones aggregated onto the 24 joints (Root is
     weightless; all finger bones, thumbs included, go to left_hand / right_hand). They are
     anny's weights as they are: not mirror-symmetric (the script prints by how much) and
     with one stray left-finger weight (6e-4) on a right-hand vertex.
  7. Extras: `mirror_index`, `phenotype_names`, `phenotype_to_betas` (quadratic
     least-squares map from the 6 phenotypes to the 10 betas).
Then it writes the .npz (np.savez, no compression, plain dtypes only, no pickles) through a
temporary file, reloads it and verifies it (see the printed report; exit status 1 if the LBS
check fails). The first run builds anny's model cache under ~/.cache/anny (about a minute;
$ANNY_CACHE_DIR moves it); a full run then takes about 1-2 minutes and ~6 GB of RAM on CPU.

Rest pose and frame of the result: T-pose (arms horizontal along +-X, palms down, legs
straight and vertical, feet ~0.2 m apart), Y up, facing +Z, metres, pelvis joint at the
origin (soles at y ~ -0.90 m for beta = 0). The legs and hands keep MPFB2's T-pose.

Joint order and names are SMPL's:
  0 pelvis, 1 left_hip, 2 right_hip, 3 spine1, 4 left_knee, 5 right_knee, 6 spine2,
  7 left_ankle, 8 right_ankle, 9 spine3, 10 left_foot, 11 right_foot, 12 neck,
  13 left_collar, 14 right_collar, 15 head, 16 left_shoulder, 17 right_shoulder,
  18 left_elbow, 19 right_elbow, 20 left_wrist, 21 right_wrist, 22 left_hand, 23 right_hand.

`phenotype_to_betas` (28, 10): betas ~= features(p) @ phenotype_to_betas with
p = (gender, age, muscle, weight, height, proportions) in anny's units ([0, 1]; adult age is
anny age 0.770 (18 years) .. 0.834 (65 years)) and
features(p) = [1, p_0..p_5, p_i * p_j for i <= j in row-major order (21 terms)].
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

SMPL_JOINT_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
]
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]

# SMPL joint -> game_engine bone whose head is the joint position.
JOINT_BONE = {
    "pelvis": "pelvis", "left_hip": "thigh_l", "right_hip": "thigh_r",
    "spine1": "spine_01", "left_knee": "calf_l", "right_knee": "calf_r",
    "spine2": "spine_02", "left_ankle": "foot_l", "right_ankle": "foot_r",
    "spine3": "spine_03", "left_foot": "ball_l", "right_foot": "ball_r",
    "neck": "neck_01", "left_collar": "clavicle_l", "right_collar": "clavicle_r",
    "head": "head", "left_shoulder": "upperarm_l", "right_shoulder": "upperarm_r",
    "left_elbow": "lowerarm_l", "right_elbow": "lowerarm_r",
    "left_wrist": "hand_l", "right_wrist": "hand_r",
    # SMPL's hand joint sits at the knuckles: the head of the middle finger's first bone.
    "left_hand": "middle_01_l", "right_hand": "middle_01_r",
}
FINGERS = ["thumb", "index", "middle", "ring", "pinky"]

PHENOTYPE_NAMES = ["gender", "age", "muscle", "weight", "height", "proportions"]
ADULT_AGE_YEARS = (18.0, 65.0)
N_BETAS = 10

# smpl = C^T anny
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def bone_to_joint(label: str) -> int:
    """The SMPL joint a game_engine bone's skinning weight goes to."""
    for joint, bone in JOINT_BONE.items():
        if bone == label and joint not in ("left_hand", "right_hand"):
            return SMPL_JOINT_NAMES.index(joint)
    for finger in FINGERS:
        for side, joint in (("_l", "left_hand"), ("_r", "right_hand")):
            if label.startswith(finger + "_") and label.endswith(side):
                return SMPL_JOINT_NAMES.index(joint)
    if label == "Root":
        return 0  # weightless (checked)
    raise ValueError(f"unmapped bone {label}")


def log(msg=""):
    print(msg, flush=True)


# ----------------------------------------------------------------------------------------
# Kinematics in anny's frame, world-aligned deltas ("local-ref"): T_c = T_p [D_c | h_c - D_c h_c]
# ----------------------------------------------------------------------------------------
def fk_local_ref(torch, D, h, parents):
    """D: (B,J,3,3) world-aligned rotations about each bone head, h: (B,J,3) rest heads.
    Returns T: (B,J,4,4) rest->posed transforms. As in anny, the root bone's delta is its
    world pose, so the root is moved to the origin: T_0 = [D_0 | -D_0 h_0]."""
    B, J = h.shape[:2]
    T = [None] * J
    eye = torch.eye(4, dtype=h.dtype).expand(B, 4, 4)
    for c in range(J):
        L = eye.clone()
        L[:, :3, :3] = D[:, c]
        L[:, :3, 3] = (h[:, c] if parents[c] >= 0 else 0.0) - (D[:, c] @ h[:, c, :, None])[..., 0]
        T[c] = L if parents[c] < 0 else T[parents[c]] @ L
    return torch.stack(T, 1)


def min_rotation(torch, u, target):
    """Smallest rotation (B,3,3) taking unit vectors u (B,3) to target (3,)."""
    t = torch.as_tensor(target, dtype=u.dtype).expand_as(u)
    v = torch.linalg.cross(u, t)
    c = (u * t).sum(-1)
    vx = torch.zeros(u.shape[0], 3, 3, dtype=u.dtype)
    vx[:, 0, 1], vx[:, 0, 2] = -v[:, 2], v[:, 1]
    vx[:, 1, 0], vx[:, 1, 2] = v[:, 2], -v[:, 0]
    vx[:, 2, 0], vx[:, 2, 1] = -v[:, 1], v[:, 0]
    I = torch.eye(3, dtype=u.dtype).expand_as(vx)
    return I + vx + (vx @ vx) / (1.0 + c)[:, None, None]


# ----------------------------------------------------------------------------------------
# SMPL-style LBS in numpy (the reference the Rust implementation must agree with)
# ----------------------------------------------------------------------------------------
def rodrigues(r):
    r = np.asarray(r, dtype=np.float64)
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def smpl_lbs(v_shaped, joints, weights, parents, pose, transl):
    """v_shaped (V,3), joints (24,3) rest positions, pose (24,3) axis-angle, transl (3,).
    Returns posed vertices and the 24 rest-relative transforms G_j [I | -j_j]."""
    J = len(parents)
    G = np.zeros((J, 4, 4))
    for c in range(J):
        L = np.eye(4)
        L[:3, :3] = rodrigues(pose[c])
        L[:3, 3] = joints[c] - (joints[parents[c]] if parents[c] >= 0 else 0.0)
        G[c] = L if parents[c] < 0 else G[parents[c]] @ L
    Grel = G.copy()
    Grel[:, :3, 3] = G[:, :3, 3] - np.einsum("jab,jb->ja", G[:, :3, :3], joints)
    Grel[:, :3, 3] += transl
    A = np.einsum("vj,jab->vab", weights.astype(np.float64), Grel)
    v = np.einsum("vab,vb->va", A[:, :3, :3], v_shaped) + A[:, :3, 3]
    return v, Grel


# ----------------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="assets/body/default_body.npz")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import torch
    import roma
    import anny
    from anny.shape_distribution import SimpleShapeDistribution
    from anny.anthropometry import BASE_MESH_WAIST_VERTICES

    torch.set_num_threads(args.threads)
    torch.set_default_dtype(torch.float64)
    t_start = time.time()
    log(f"anny {anny.__version__}, torch {torch.__version__}, numpy {np.__version__}")
    if anny.__version__ != "0.6.2":
        log(f"WARNING: built and checked against anny 0.6.2, found {anny.__version__}")

    # -- model ---------------------------------------------------------------------------
    topology = "anny-noeyes-notongue"
    model = anny.Anny(rig="game_engine", topology=topology, skinning_method="lbs",
                      pose_parameterization="local-ref")
    assert model.dtype == torch.float64
    assert model.phenotype_labels == PHENOTYPE_NAMES, model.phenotype_labels
    labels = list(model.bone_labels)
    parents = list(model.bone_parents)
    nb = len(labels)
    faces_anny = model.faces.numpy().astype(np.int64)
    V = model.template_vertices.shape[0]
    log(f"topology {topology}: {V} vertices, {len(faces_anny)} faces; rig game_engine: {nb} bones")
    dense_w = model.dense_vertex_bone_weights.numpy()  # (V, 53)
    assert np.all(dense_w[:, labels.index("Root")] == 0), "Root bone has skinning weight"

    # -- T-pose deltas (bone-local Blender Euler 'XYZ' = extrinsic x, y, z) ----------------
    tpose_path = anny.paths.get_anny_root_dir() / "data/mpfb2/poses/game_engine_fk/t-pose.json"
    tpose = json.load(open(tpose_path))["bone_rotations"]
    E_local = torch.eye(3).repeat(nb, 1, 1)
    for name, euler in tpose.items():
        E_local[labels.index(name)] = roma.euler_to_rotmat("xyz", torch.tensor(euler))
    arm_chain = [("upperarm_l", "lowerarm_l", +1.0), ("lowerarm_l", "hand_l", +1.0),
                 ("upperarm_r", "lowerarm_r", -1.0), ("lowerarm_r", "hand_r", -1.0)]

    def tpose_transforms(rest_heads, rest_poses):
        """World-aligned T-pose deltas D (B,53,3,3) and transforms T (B,53,4,4)."""
        R = rest_poses[:, :, :3, :3]
        D = R @ E_local[None] @ R.transpose(-1, -2)  # bone-local -> world-aligned
        T = fk_local_ref(torch, D, rest_heads, parents)
        # upper arms first, then forearms: exact horizontal, straight arms
        for stage in (0, 1):
            for a, b, sign in arm_chain[stage::2]:
                ia, ib = labels.index(a), labels.index(b)
                Ap = T[:, parents[ia], :3, :3]
                u = (T[:, ia, :3, :3] @ (rest_heads[:, ib] - rest_heads[:, ia])[..., None])[..., 0]
                u = u / u.norm(dim=-1, keepdim=True)
                Q = min_rotation(torch, u, [sign, 0.0, 0.0])
                D[:, ia] = Ap.transpose(-1, -2) @ Q @ Ap @ D[:, ia]
            T = fk_local_ref(torch, D, rest_heads, parents)
        return D, T

    W_dense = torch.as_tensor(dense_w)

    def skin(T, verts):
        A = torch.einsum("vj,bjik->bvik", W_dense, T[:, :, :3, :])
        return (A[..., :3] * verts[:, :, None, :]).sum(-1) + A[..., 3]

    joint_bones = [labels.index(JOINT_BONE[n]) for n in SMPL_JOINT_NAMES]

    def to_smpl(x):  # (..., 3) anny -> smpl: x_smpl = C^T x_anny
        return x @ C  # row vectors: (C^T x)^T = x^T C

    # -- sampling ------------------------------------------------------------------------
    torch.manual_seed(args.seed)
    dist = SimpleShapeDistribution(
        model,
        morphological_age_distribution=torch.distributions.Uniform(
            torch.tensor(ADULT_AGE_YEARS[0]), torch.tensor(ADULT_AGE_YEARS[1])),
    )
    years, ph = dist.sample(args.samples)
    P = torch.stack([ph[k] for k in PHENOTYPE_NAMES], 1)  # (N, 6)
    N = P.shape[0]
    log(f"sampled {N} adult phenotypes (seed {args.seed}), morphological age "
        f"{years.min():.1f}..{years.max():.1f} years")
    for i, k in enumerate(PHENOTYPE_NAMES):
        log(f"  {k:12s} min {P[:, i].min():.3f}  mean {P[:, i].mean():.3f}  max {P[:, i].max():.3f}")

    Xv = np.zeros((N, V, 3))
    Xj = np.zeros((N, 24, 3))
    with torch.no_grad():
        for s in range(0, N, args.chunk):
            p = P[s:s + args.chunk]
            out = model(phenotype_kwargs=p)
            heads, poses = out["rest_bone_heads"], out["rest_bone_poses"]
            D, T = tpose_transforms(heads, poses)
            vt = skin(T, out["rest_vertices"])
            jt = (T[:, :, :3, :3] @ heads[..., None])[..., 0] + T[:, :, :3, 3]
            if s == 0:  # anny's own forward with the same deltas must agree
                Dh = torch.eye(4).repeat(p.shape[0], nb, 1, 1)
                Dh[:, :, :3, :3] = D
                chk = model(pose_parameters=Dh, phenotype_kwargs=p, pose_parameterization="local-ref")
                err = (chk["vertices"] - vt).abs().max().item()
                errj = (chk["bone_poses"][:, :, :3, 3] - jt).abs().max().item()
                log(f"  T-pose FK/LBS vs anny.forward(local-ref): max |dv| {err:.2e} m, |dj| {errj:.2e} m")
                assert err < 1e-9 and errj < 1e-9
            vt, jt = to_smpl(vt.numpy()), to_smpl(jt.numpy())[:, joint_bones]
            pelvis = jt[:, :1].copy()
            Xv[s:s + len(p)] = vt - pelvis
            Xj[s:s + len(p)] = jt - pelvis
            if (s + len(p)) % 500 == 0 or s + len(p) == N:
                log(f"  T-posed {s + len(p)}/{N}  ({time.time() - t_start:.0f} s)")

    heights = Xv[:, :, 1].max(1) - Xv[:, :, 1].min(1)
    male = P[:, 0].numpy() < 0.5
    log(f"sample statures: mean {heights.mean():.3f} m, sd {heights.std():.3f}, "
        f"min {heights.min():.3f}, max {heights.max():.3f}; gender<0.5 mean {heights[male].mean():.3f}, "
        f">=0.5 mean {heights[~male].mean():.3f}")

    # -- PCA -----------------------------------------------------------------------------
    X = Xv.reshape(N, -1)
    mu = X.mean(0)
    Xc = X - mu
    G = Xc @ Xc.T
    evals, evecs = np.linalg.eigh(G)
    order = np.argsort(evals)[::-1]
    evals, evecs = evals[order], evecs[:, order]
    var = evals / (N - 1)
    sd = np.sqrt(var[:N_BETAS])
    U = (Xc.T @ evecs[:, :N_BETAS]) / np.sqrt(evals[:N_BETAS])  # (3V, K) orthonormal
    betas = Xc @ U / sd  # (N, K), unit variance
    dirs = (U * sd).T.reshape(N_BETAS, V, 3)
    v_template = mu.reshape(V, 3)

    # signs: +beta_0 taller, others bigger volume
    faces = faces_anny.copy()

    def volume(v):
        a, b, c = v[..., faces[:, 0], :], v[..., faces[:, 1], :], v[..., faces[:, 2], :]
        return np.einsum("...i,...i->...", np.cross(a, b), c).sum(-1) / 6.0

    flipped = volume(v_template) < 0
    if flipped:
        faces = faces[:, [0, 2, 1]]
    log(f"faces: anny's winding {'reversed' if flipped else 'kept'} (outward normals in SMPL's frame)")

    def stature(v):
        return v[..., 1].max(-1) - v[..., 1].min(-1)

    for k in range(N_BETAS):
        if k == 0:
            up = stature(v_template + dirs[k]) - stature(v_template - dirs[k])
        else:
            up = volume(v_template + dirs[k]) - volume(v_template - dirs[k])
        if up < 0:
            dirs[k] *= -1
            betas[:, k] *= -1
            U[:, k] *= -1

    cum = np.cumsum(var) / var.sum()
    log("PCA: explained variance (cumulative) " +
        ", ".join(f"{k + 1}:{cum[k]:.4f}" for k in [0, 1, 2, 3, 4, 9, 15, 31]))
    del Xc, G, X
    rerr = np.concatenate([np.linalg.norm((mu + (betas[s:s + 200] * sd) @ U.T).reshape(-1, V, 3)
                                          - Xv[s:s + 200], axis=-1) for s in range(0, N, 200)])
    log(f"PCA-10 vertex reconstruction error over the samples: mean {rerr.mean() * 1e3:.2f} mm, "
        f"per-body max mean {rerr.mean(1).max() * 1e3:.2f} mm, max {rerr.max() * 1e3:.1f} mm")

    # -- joints --------------------------------------------------------------------------
    j_template = Xj.mean(0)
    Jc = (Xj - j_template).reshape(N, -1)
    j_dirs = np.linalg.lstsq(betas, Jc, rcond=None)[0]  # (K, 72)
    jres = np.linalg.norm((Jc - betas @ j_dirs).reshape(N, 24, 3), axis=-1)
    j_shapedirs = j_dirs.reshape(N_BETAS, 24, 3)
    log(f"joints = j_template + j_shapedirs beta, residual vs anny's bone heads over the samples: "
        f"mean {jres.mean() * 1e3:.2f} mm, max {jres.max() * 1e3:.1f} mm "
        f"(pelvis {jres[:, 0].max():.1e})")
    # how SMPL does it: is there an exact linear vertex -> joint map? (fit on half, test on half)
    half = N // 2
    Ytr = Xj[:half].reshape(half, -1)
    # regress each joint coordinate from the same coordinate of all vertices, ridge-free
    # minimum-norm solution via the samples' Gram matrix
    Xtr = Xv[:half]
    pred_err = []
    for ax in range(3):
        A = Xtr[:, :, ax]  # (half, V)
        Gm = A @ A.T
        coef = np.linalg.lstsq(Gm, Ytr.reshape(half, 24, 3)[:, :, ax], rcond=None)[0]
        Rm = A.T @ coef  # (V, 24) min-norm
        pred = Xv[half:, :, ax] @ Rm
        pred_err.append(np.abs(pred - Xj[half:, :, ax]).max())
    log(f"  anny's bone heads are means of helper ('joint cube') vertices that the body topology "
        f"drops; a dense (all-vertex, non-local) least-squares regressor fitted on {half} bodies "
        f"predicts the other {N - half} to {max(pred_err) * 1e3:.3f} mm max, only because the "
        f"shape space is low-dimensional: no local SMPL-style J_regressor is exact, so the joints "
        f"are written as j_template + j_shapedirs")
    del Xtr, A, Gm, Rm, pred

    # -- skinning weights ----------------------------------------------------------------
    map_b = np.array([bone_to_joint(l) for l in labels])
    weights = np.zeros((V, 24))
    np.add.at(weights.T, map_b, dense_w.T)
    weights = np.clip(weights, 0.0, None)
    weights /= weights.sum(1, keepdims=True)
    weights32 = weights.astype(np.float32)
    bad_rows = int((np.abs(weights32.astype(np.float64).sum(1) - 1) > 1e-6).sum())

    # -- extras ---------------------------------------------------------------------------
    mirrored = v_template * np.array([-1.0, 1.0, 1.0])
    mirror_index = np.zeros(V, dtype=np.int64)
    mirror_dist = np.zeros(V)
    sq = (v_template ** 2).sum(1)
    for s in range(0, V, 1000):
        m = mirrored[s:s + 1000]
        d2 = (m ** 2).sum(1)[:, None] - 2 * m @ v_template.T + sq[None]
        mirror_index[s:s + 1000] = d2.argmin(1)
    mirror_dist = np.linalg.norm(v_template[mirror_index] - mirrored, axis=-1)
    involution = int((mirror_index[mirror_index] != np.arange(V)).sum())

    F28 = quad_features(P.numpy())
    p2b, *_ = np.linalg.lstsq(F28, betas, rcond=None)
    F7 = F28[:, :7]
    p2b_lin, *_ = np.linalg.lstsq(F7, betas, rcond=None)
    rms_q = np.sqrt(((F28 @ p2b - betas) ** 2).mean(0))
    rms_l = np.sqrt(((F7 @ p2b_lin - betas) ** 2).mean(0))
    b_fit = F28 @ p2b
    fit_err = np.concatenate([np.linalg.norm((b_fit[s:s + 200] @ dirs.reshape(N_BETAS, -1)
                                              + v_template.reshape(-1)).reshape(-1, V, 3)
                                             - Xv[s:s + 200], axis=-1) for s in range(0, N, 200)])

    # -- write ---------------------------------------------------------------------------
    out = {
        "v_template": v_template.astype(np.float32),
        "f": faces.astype(np.int32),
        "shapedirs": np.ascontiguousarray(dirs.transpose(1, 2, 0)).astype(np.float32),  # (V,3,K)
        "j_template": j_template.astype(np.float32),
        "j_shapedirs": np.ascontiguousarray(j_shapedirs.transpose(1, 2, 0)).astype(np.float32),
        "weights": weights32,
        "kintree_table": np.stack([np.array(SMPL_PARENTS), np.arange(24)]).astype(np.int64),
        "mirror_index": mirror_index.astype(np.int32),
        "phenotype_names": np.array(PHENOTYPE_NAMES, dtype="S11"),
        "phenotype_to_betas": p2b.astype(np.float32),
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    tmp = args.out + ".tmp.npz"
    np.savez(tmp, **out)
    os.replace(tmp, args.out)

    # -- verification (on the arrays as written) -------------------------------------------
    z = np.load(args.out, allow_pickle=False)
    log("")
    log(f"wrote {args.out} ({os.path.getsize(args.out) / 2**20:.2f} MiB, np.savez uncompressed)")
    for k in z.files:
        log(f"  {k:20s} {str(z[k].shape):16s} {z[k].dtype}")
    vt = z["v_template"].astype(np.float64)
    S = z["shapedirs"].astype(np.float64)
    W = z["weights"].astype(np.float64)
    f = z["f"].astype(np.int64)
    jt0 = z["j_template"].astype(np.float64)
    jS = z["j_shapedirs"].astype(np.float64)

    def shaped(beta):
        return vt + S @ beta, jt0 + jS @ beta

    log("")
    log("== verification ==")
    log(f"V = {len(vt)}, F = {len(f)}  (topology {topology})")
    log(f"weights: min {W.min():.3g}, rows not summing to 1 within 1e-6: {bad_rows}, "
        f"max |row sum - 1| {np.abs(W.sum(1) - 1).max():.1e}")
    # closed, consistently oriented
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    keys = e[:, 0] * V + e[:, 1]
    rkeys = e[:, 1] * V + e[:, 0]
    uniq, cnt = np.unique(keys, return_counts=True)
    directed_dupes = int((cnt > 1).sum())
    missing_twin = int((~np.isin(rkeys, keys)).sum())
    n_edges = len(np.unique(np.minimum(e[:, 0], e[:, 1]) * V + np.maximum(e[:, 0], e[:, 1])))
    used = len(np.unique(f))
    chi = used - n_edges + len(f)
    log(f"mesh: every directed edge has its opposite twin: {missing_twin == 0} "
        f"(missing {missing_twin}, duplicated {directed_dupes}) -> closed and consistently oriented; "
        f"unused vertices {V - used}; Euler characteristic {chi} (genus {(2 - chi) // 2} if connected)")
    log(f"  connected components: {components(f, V)}")
    vol0 = volume(vt)
    log(f"signed volume at beta = 0: {vol0 * 1e3:.2f} litres (> 0: outward normals, CCW from outside)")
    v0, j0 = shaped(np.zeros(N_BETAS))
    log(f"origin: pelvis joint at {j0[0].round(6)}; soles at y = {v0[:, 1].min():.4f} m, "
        f"top of head y = {v0[:, 1].max():.4f} m")
    log(f"height (max y - min y) at beta = 0: {stature(v0):.4f} m")
    for b0 in (-2.0, 2.0):
        bb = np.zeros(N_BETAS)
        bb[0] = b0
        log(f"  at beta_0 = {b0:+.0f}: {stature(shaped(bb)[0]):.4f} m")
    J = lambda n: SMPL_JOINT_NAMES.index(n)
    for side in ("left", "right"):
        sh, el, wr, hd = j0[J(side + "_shoulder")], j0[J(side + "_elbow")], j0[J(side + "_wrist")], j0[J(side + "_hand")]
        log(f"arm {side}: shoulder y {sh[1]:.4f}, elbow y {el[1]:.4f}, wrist y {wr[1]:.4f} "
            f"(wrist - shoulder {1e3 * (wr[1] - sh[1]):+.3f} mm), z shoulder/elbow/wrist "
            f"{sh[2]:.4f}/{el[2]:.4f}/{wr[2]:.4f}, hand(knuckles) y {hd[1]:.4f} z {hd[2]:.4f}")
    worst = 0.0
    for k in range(N_BETAS):
        for sgn in (-3, 3):
            bb = np.zeros(N_BETAS)
            bb[k] = sgn
            jj = shaped(bb)[1]
            for side in ("left", "right"):
                worst = max(worst, abs(jj[J(side + "_wrist")][1] - jj[J(side + "_shoulder")][1]),
                            abs(jj[J(side + "_elbow")][1] - jj[J(side + "_shoulder")][1]))
    log(f"  over beta_k = +-3 (each k): max |wrist or elbow y - shoulder y| {worst * 1e3:.3f} mm")
    for side in ("left", "right"):
        log(f"leg {side}: hip {j0[J(side + '_hip')].round(4)}, knee {j0[J(side + '_knee')].round(4)}, "
            f"ankle {j0[J(side + '_ankle')].round(4)}, foot {j0[J(side + '_foot')].round(4)}")
    im = int(mirror_dist.argmax())
    log(f"mirror_index: mirror[mirror[i]] != i for {involution} vertices, self-partners (x~0) "
        f"{int((mirror_index == np.arange(V)).sum())}; template asymmetry |v[mirror[i]] - mirror(v[i])|: "
        f"max {mirror_dist.max() * 1e3:.3f} mm (vertex {im} at {vt[im].round(3)}), mean "
        f"{mirror_dist.mean() * 1e3:.4f} mm, {int((mirror_dist > 1e-3).sum())} vertices over 1 mm")
    names_sw = [SMPL_JOINT_NAMES.index(n.replace("left", "X").replace("right", "left").replace("X", "right"))
                for n in SMPL_JOINT_NAMES]
    wd = np.abs(W[mirror_index][:, names_sw] - W).max(1)
    log(f"  skinning-weight asymmetry (anny's weights, kept as they are): max {wd.max():.3f}, "
        f"rows differing from their mirror by > 0.01: {int((wd > 0.01).sum())}")
    si = self_intersections(vt, f)
    log(f"self-intersecting triangle pairs at beta = 0 (T-pose, pairs sharing no vertex): {len(si)}"
        + (": near joints " + ", ".join(f"{SMPL_JOINT_NAMES[j]} {c}" for j, c in
           zip(*np.unique(np.linalg.norm(vt[f[si[:, 0]]].mean(1)[:, None] - j0[None], axis=-1)
                          .argmin(1), return_counts=True))) if len(si) else ""))
    log(f"phenotype_to_betas (quadratic, 28 terms): RMS error per beta " +
        " ".join(f"{x:.3f}" for x in rms_q) + f"; linear (7 terms): " + " ".join(f"{x:.3f}" for x in rms_l))
    p2b32 = z["phenotype_to_betas"].astype(np.float64)
    log(f"  float32 coefficients change the fitted betas by at most "
        f"{np.abs(F28 @ p2b32 - F28 @ p2b).max():.1e}")
    log(f"  vertices from fitted betas vs the sample bodies: mean {fit_err.mean() * 1e3:.2f} mm, "
        f"max {fit_err.max() * 1e3:.1f} mm (PCA alone: mean {rerr.mean() * 1e3:.2f} mm)")

    # -- what the coefficients do ----------------------------------------------------------
    base_idx = model.base_mesh_vertex_indices.numpy().tolist()
    waist = [base_idx.index(i) for i in BASE_MESH_WAIST_VERTICES]

    def girth(v):
        w = v[waist]
        return np.linalg.norm(w - np.roll(w, 1, 0), axis=-1).sum()

    def measures(v, j):
        return dict(height=stature(v), waist=girth(v), volume=volume(v) * 1e3,
                    shoulder_w=abs(j[J("left_shoulder")][0] - j[J("right_shoulder")][0]),
                    hip_w=abs(j[J("left_hip")][0] - j[J("right_hip")][0]),
                    leg=j[J("left_hip")][1] - v[:, 1].min(),
                    arm=np.linalg.norm(j[J("left_wrist")] - j[J("left_shoulder")]))

    log("")
    log("coefficient effects (height m, waist girth m, volume litres, shoulder-joint width m, "
        "hip-joint width m, leg length hip-joint-to-sole m, arm shoulder-to-wrist m) and "
        "correlation of beta_k with the phenotypes over the samples:")
    corr = np.array([[np.corrcoef(betas[:, k], P[:, i].numpy())[0, 1] for i in range(6)]
                     for k in range(N_BETAS)])
    for k in range(N_BETAS):
        row = []
        for b0 in (-2.0, 0.0, 2.0):
            bb = np.zeros(N_BETAS)
            bb[k] = b0
            row.append(measures(*shaped(bb)))
        txt = "  ".join(f"{name} " + "/".join(f"{r[name]:.3f}" for r in row) for name in row[0])
        cc = " ".join(f"{PHENOTYPE_NAMES[i][:4]} {corr[k, i]:+.2f}" for i in range(6))
        dk = np.linalg.norm(S[:, :, k], axis=-1)
        log(f"beta_{k} (share of variance {var[k] / var.sum():.4f}; vertex displacement per unit: "
            f"RMS {np.sqrt((dk ** 2).mean()) * 1e3:.1f} mm, max {dk.max() * 1e3:.1f} mm) -2/0/+2: {txt}")
        log(f"        corr: {cc}")

    # -- LBS check against anny's own skinning -----------------------------------------------
    log("")
    lbs_check(model, torch, labels, parents, Xv, Xj, betas, z, joint_bones, P, tpose_transforms, to_smpl)
    log(f"done in {time.time() - t_start:.0f} s")


def quad_features(p):
    n = p.shape[1]
    cols = [np.ones(len(p))] + [p[:, i] for i in range(n)]
    cols += [p[:, i] * p[:, j] for i in range(n) for j in range(i, n)]
    return np.stack(cols, 1)


def self_intersections(v, f):
    """Pairs of triangles sharing no vertex that intersect (an edge of one crosses the other)."""
    tri = v[f]  # (F,3,3)
    lo, hi = tri.min(1), tri.max(1)
    h = 0.01  # grid cell (m); each triangle goes into every cell its bounding box touches
    c0 = np.floor((lo - lo.min(0)) / h).astype(np.int64)
    c1 = np.floor((hi - lo.min(0)) / h).astype(np.int64)
    dims = c1.max(0) + 1
    span = c1 - c0 + 1
    cnt = span.prod(1)
    tid = np.repeat(np.arange(len(f)), cnt)
    k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    sp = span[tid]
    cx = c0[tid, 0] + k % sp[:, 0]
    cy = c0[tid, 1] + (k // sp[:, 0]) % sp[:, 1]
    cz = c0[tid, 2] + k // (sp[:, 0] * sp[:, 1])
    key = (cx * dims[1] + cy) * dims[2] + cz
    order = np.lexsort((tid, key))
    key, tid = key[order], tid[order]
    pairs = []
    for off in range(1, len(key)):
        same = key[off:] == key[:-off]
        if not same.any():
            break
        pairs.append(np.stack([tid[:-off][same], tid[off:][same]], 1))
    pr = np.unique(np.concatenate(pairs), axis=0)
    ov = np.all((lo[pr[:, 0]] <= hi[pr[:, 1]]) & (lo[pr[:, 1]] <= hi[pr[:, 0]]), 1)
    pr = pr[ov]
    share = (f[pr[:, 0]][:, :, None] == f[pr[:, 1]][:, None, :]).any((1, 2))
    pr = pr[~share]

    def seg_hits(A, B):  # any edge of triangles A crosses triangle B (Moller-Trumbore)
        hit = np.zeros(len(A), bool)
        for i in range(3):
            p0, p1 = A[:, i], A[:, (i + 1) % 3]
            d = p1 - p0
            e1, e2 = B[:, 1] - B[:, 0], B[:, 2] - B[:, 0]
            pv = np.cross(d, e2)
            det = (e1 * pv).sum(1)
            ok = np.abs(det) > 1e-18
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            tv = p0 - B[:, 0]
            u = (tv * pv).sum(1) * inv
            qv = np.cross(tv, e1)
            w = (d * qv).sum(1) * inv
            t = (e2 * qv).sum(1) * inv
            hit |= ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0) & (t <= 1)
        return hit

    A, B = tri[pr[:, 0]], tri[pr[:, 1]]
    return pr[seg_hits(A, B) | seg_hits(B, A)]


def components(f, V):
    parent = np.arange(V)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in np.concatenate([f[:, [0, 1]], f[:, [1, 2]]]):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    return len({find(x) for x in np.unique(f)})


def lbs_check(model, torch, labels, parents, Xv, Xj, betas, z, joint_bones, P, tpose_transforms, to_smpl):
    """Pose a rest body with anny's own FK + skinning (53 bones, its weights, local-ref deltas)
    and with an SMPL-style numpy LBS of the exported 24-joint arrays; compare."""
    import dataclasses
    import anny

    nb = len(labels)
    W = z["weights"]
    kin = z["kintree_table"]
    par = [int(x) for x in kin[0]]
    vt = z["v_template"].astype(np.float64)
    S = z["shapedirs"].astype(np.float64)
    jt0 = z["j_template"].astype(np.float64)
    jS = z["j_shapedirs"].astype(np.float64)
    bone_joint = np.array([bone_to_joint(l) for l in labels])

    s = 0  # first sample
    with torch.no_grad():
        out = model(phenotype_kwargs=P[s:s + 1])
        heads, poses = out["rest_bone_heads"], out["rest_bone_poses"]
        _, T = tpose_transforms(heads, poses)
        th = ((T[:, :, :3, :3] @ heads[..., None])[..., 0] + T[:, :, :3, 3])[0]
        tt = ((T[:, :, :3, :3] @ out["rest_bone_tails"][..., None])[..., 0] + T[:, :, :3, 3])[0]
    pelvis_smpl = to_smpl(th.numpy())[labels.index("pelvis")]

    rng = np.random.default_rng(123)
    pose = rng.normal(scale=0.4, size=(24, 3))
    transl = np.array([0.1, -0.2, 0.3])

    def anny_pose(rest_v_smpl, rest_j_smpl):
        # anny model whose rest is the given T-posed body (in anny's frame, origin shifted back)
        v_anny = (rest_v_smpl + pelvis_smpl) @ C.T
        data = model.to_model_data()
        zero = torch.zeros_like
        data = dataclasses.replace(
            data,
            template_vertices=torch.as_tensor(v_anny),
            blendshapes=zero(data.blendshapes),
            template_bone_heads=th.clone(), bone_heads_blendshapes=zero(data.bone_heads_blendshapes),
            template_bone_tails=tt.clone(), bone_tails_blendshapes=zero(data.bone_tails_blendshapes),
        )
        m2 = anny.Anny.from_model_data(data, skinning_method="lbs", pose_parameterization="local-ref",
                                       bone_orientation="blender", root_identity_orientation=True)
        # SMPL transforms of the exported model, then each anny bone follows its joint's transform,
        # expressed in anny's frame: T_c = Phi^-1 G_j(c) Phi with Phi(x) = C^T x - pelvis
        _, Grel = smpl_lbs(rest_v_smpl[:1], rest_j_smpl, W[:1], par, pose, transl)
        Phi = np.eye(4)
        Phi[:3, :3] = C.T
        Phi[:3, 3] = -pelvis_smpl
        Tdes = np.linalg.inv(Phi)[None] @ Grel[bone_joint] @ Phi[None]  # (53,4,4)
        h = th.numpy()
        Dh = np.tile(np.eye(4), (nb, 1, 1))
        for c in range(nb):
            if parents[c] < 0:
                Dh[c, :3, :3] = Tdes[c, :3, :3]
                Dh[c, :3, 3] = Tdes[c, :3, 3] + Tdes[c, :3, :3] @ h[c]
            else:
                L = np.linalg.inv(Tdes[parents[c]]) @ Tdes[c]
                Dh[c, :3, :3] = L[:3, :3]
                Dh[c, :3, 3] = L[:3, 3] - h[c] + L[:3, :3] @ h[c]
        with torch.no_grad():
            o = m2(pose_parameters=torch.as_tensor(Dh)[None], phenotype_kwargs=P[s:s + 1])
        assert (o["rest_vertices"][0].numpy() - v_anny).__abs__().max() < 1e-12
        return to_smpl(o["vertices"][0].numpy()) - pelvis_smpl

    # 1. the sample's own (exact, not PCA-projected) T-posed body with the exported weights/tree
    ours, _ = smpl_lbs(Xv[s], Xj[s], W, par, pose, transl)
    ref = anny_pose(Xv[s], Xj[s])
    e1 = np.linalg.norm(ours - ref, axis=-1)
    # 2. the exported shape space at this sample's betas (template + shapedirs, joints from j_*)
    vb = vt + S @ betas[s]
    jb = jt0 + jS @ betas[s]
    ours2, _ = smpl_lbs(vb, jb, W, par, pose, transl)
    ref2 = anny_pose(vb, jb)
    e2 = np.linalg.norm(ours2 - ref2, axis=-1)
    disp = np.linalg.norm(ref - (Xv[s] + transl), axis=-1)
    log(f"LBS check, random pose (axis-angle ~N(0, 0.4 rad) on all 24 joints incl. global orient, "
        f"transl {transl.tolist()}), mean vertex displacement {disp.mean():.3f} m:")
    log(f"  numpy SMPL-style LBS of the exported weights/kintree vs anny's own FK+skinning "
        f"(53 bones, local-ref deltas) on sample {s}'s exact T-posed body: max {e1.max():.2e} m, "
        f"mean {e1.mean():.2e} m")
    log(f"  same on the exported shape space at that sample's betas (v_template + shapedirs, "
        f"j_template + j_shapedirs): max {e2.max():.2e} m, mean {e2.mean():.2e} m")
    # 3. rest pose reproduces the template; a 90 degree left elbow bend about +Y (T-pose forearm
    #    swings forward, to +Z)
    zero_pose = np.zeros((24, 3))
    v0, _ = smpl_lbs(vt, jt0, W, par, zero_pose, np.zeros(3))
    bend = np.zeros((24, 3))
    bend[SMPL_JOINT_NAMES.index("left_elbow")] = [0.0, -math.pi / 2, 0.0]
    v1, _ = smpl_lbs(vt, jt0, W, par, bend, np.zeros(3))
    hand = SMPL_JOINT_NAMES.index("left_wrist")
    _, Gb = smpl_lbs(vt[:1], jt0, W[:1], par, bend, np.zeros(3))
    wrist = Gb[hand, :3, :3] @ jt0[hand] + Gb[hand, :3, 3]
    right = vt[:, 0] < -0.05
    moved = np.linalg.norm(v1 - vt, axis=-1)
    n_stray = int((W[right][:, [SMPL_JOINT_NAMES.index(n) for n in ("left_elbow", "left_wrist", "left_hand")]] > 0)
                  .any(1).sum())
    log(f"  rest pose reproduces v_template: max {np.abs(v0 - vt).max():.1e} m; left elbow "
        f"-90 deg about Y: wrist {jt0[hand].round(3)} -> {wrist.round(3)} (forearm now along +Z); "
        f"vertices with x < -0.05 (right side) that moved: {int((moved[right] > 1e-6).sum())}, "
        f"max {moved[right].max() * 1e3:.2f} mm ({n_stray} right-hand vertex with a stray "
        f"left-finger weight in anny's data, kept)")
    if e1.max() > 1e-5 or e2.max() > 1e-5:
        log("LBS CHECK FAILED")
        sys.exit(1)


if __name__ == "__main__":
    main()
