#!/usr/bin/env python3
"""MakeHuman bodies in MPFB2's T-pose with the cmu_mb rig's joints: the fit set of the rig's
cross-family joint rules (docs/rig.md, "Joints on other body families").

    cargo run --release --example makehuman_truth -- OUT m1=male,age=0.6 ...
    pipeline/makehuman_tpose.py OUT/m1 [OUT/m2 ...]

Each folder holds `base.xyz` (every vertex of the shaped base mesh, decimetres, MakeHuman's
frame, A-pose) from the example. This poses it as MPFB2 does in Blender: the `cmu_mb` rig
(`rigs/standard/rig.cmu_mb.json`: heads and tails at the centroids of their joint cubes, or the
mean of listed vertices, bone frames from head, tail and roll as Blender builds them), its pose
`poses/cmu_mb_fk/t-pose.json` (Euler XYZ rotations in the bones' frames), linear blend skinning
with `weights.cmu_mb.json`. It writes `mesh.ply` (the skin, binary, mm, avatar frame: +Y up,
facing +Z, feet on y = 0, x = z = 0 below the `Hips` head) and `joints.csv` (the 13 evaluation
joints: the posed heads of Neck, RightArm, RightForeArm, RightHand, RightUpLeg, RightLeg,
RightFoot and the Left twins), replacing the example's (which are in the importer's own T-pose),
and `skeleton.csv` (all 21 tracker joints at the posed heads of `SKELETON`'s bones, for
`makehuman_truth --repose`, which rigs this skin on them to film it). Checked against the
independent validation persons (docs/rig.md). Standard library only.
"""
import json
import math
import os
import struct
import sys

MH = os.environ.get("AVATAR_MAKEHUMAN_DIR") or os.path.expanduser("~/.cache/avatar/makehuman")
EVAL = [
    ("neck", "Neck"), ("r_shoulder", "RightArm"), ("r_elbow", "RightForeArm"),
    ("r_wrist", "RightHand"), ("l_shoulder", "LeftArm"), ("l_elbow", "LeftForeArm"),
    ("l_wrist", "LeftHand"), ("r_hip", "RightUpLeg"), ("r_knee", "RightLeg"),
    ("r_ankle", "RightFoot"), ("l_hip", "LeftUpLeg"), ("l_knee", "LeftLeg"),
    ("l_ankle", "LeftFoot"),
]

# Every tracker joint (`body::human::JOINT_NAMES`) at a cmu_mb bone's head; the spine is put
# back where the tracker defines it by `makehuman_truth --repose`.
SKELETON = [
    ("pelvis", "Hips"), ("spine", "Spine"), ("chest", "Spine1"), ("neck", "Neck"), ("head", "Head"),
    ("l_collar", "LeftShoulder"), ("l_shoulder", "LeftArm"), ("l_elbow", "LeftForeArm"),
    ("l_wrist", "LeftHand"), ("r_collar", "RightShoulder"), ("r_shoulder", "RightArm"),
    ("r_elbow", "RightForeArm"), ("r_wrist", "RightHand"), ("l_hip", "LeftUpLeg"),
    ("l_knee", "LeftLeg"), ("l_ankle", "LeftFoot"), ("l_toe", "LeftToeBase"), ("r_hip", "RightUpLeg"),
    ("r_knee", "RightLeg"), ("r_ankle", "RightFoot"), ("r_toe", "RightToeBase"),
]


def read_base():
    groups, faces, cur, nv = {}, [], None, 0
    with open(os.path.join(MH, "3dobjs/base.obj")) as f:
        for line in f:
            if line.startswith("v "):
                nv += 1
            elif line.startswith("g "):
                cur = line.split()[1]
                groups.setdefault(cur, set())
            elif line.startswith("f "):
                idx = [int(w.split("/")[0]) - 1 for w in line.split()[1:]]
                groups[cur].update(idx)
                if cur == "body":
                    faces.append(idx)
    return nv, groups, faces


def sub(a, b):
    return [a[i] - b[i] for i in range(3)]


def norm(a):
    n = math.sqrt(sum(x * x for x in a))
    return [x / n for x in a]


def mat_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def mat_vec(m, v):
    return [m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] + m[i][3] for i in range(3)]


def inverse_rigid(m):
    r = [[m[j][i] for j in range(3)] for i in range(3)]
    t = [-sum(r[i][k] * m[k][3] for k in range(3)) for i in range(3)]
    return [r[0] + [t[0]], r[1] + [t[1]], r[2] + [t[2]], [0, 0, 0, 1]]


def axis_angle(axis, a):
    x, y, z = axis
    c, s, t = math.cos(a), math.sin(a), 1 - math.cos(a)
    return [[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c]]


def bone_matrix(head, tail, roll):
    """Blender's vec_roll_to_mat3: the bone's Y axis along head->tail, turned by roll."""
    x, y, z = norm(sub(tail, head))
    theta = 1 + y
    theta_alt = x * x + z * z
    if theta > 1e-5 or theta_alt > 2.5e-4:
        if theta <= 1e-5:
            theta = theta_alt * 0.5 + theta_alt * theta_alt * 0.125
        # columns: X, Y (= the bone), Z
        c0 = [1 - x * x / theta, -x, -x * z / theta]
        c1 = [x, y, z]
        c2 = [-x * z / theta, -z, 1 - z * z / theta]
    else:
        c0, c1, c2 = [-1, 0, 0], [0, -1, 0], [0, 0, 1]
    b = [[c0[i], c1[i], c2[i]] for i in range(3)]
    r = axis_angle([x, y, z], roll)
    m = [[sum(r[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return [m[0] + [head[0]], m[1] + [head[1]], m[2] + [head[2]], [0, 0, 0, 1]]


def euler_xyz(e):
    ex, ey, ez = e
    rx = [[1, 0, 0], [0, math.cos(ex), -math.sin(ex)], [0, math.sin(ex), math.cos(ex)]]
    ry = [[math.cos(ey), 0, math.sin(ey)], [0, 1, 0], [-math.sin(ey), 0, math.cos(ey)]]
    rz = [[math.cos(ez), -math.sin(ez), 0], [math.sin(ez), math.cos(ez), 0], [0, 0, 1]]
    m3 = lambda a, b: [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    m = m3(rz, m3(ry, rx))
    return [m[0] + [0], m[1] + [0], m[2] + [0], [0, 0, 0, 1]]


def pose(folder, base, rig, weights, tpose):
    nv, groups, faces = base
    mh = [list(map(float, l.split())) for l in open(os.path.join(folder, "base.xyz"))]
    assert len(mh) == nv, f"{folder}: base.xyz has {len(mh)} vertices, base.obj {nv}"
    # Blender's frame (Z up, -Y forward) from MakeHuman's (Y up, +Z forward).
    bl = [[p[0], -p[2], p[1]] for p in mh]

    def centroid(idx):
        idx = list(idx)
        return [sum(bl[i][k] for i in idx) / len(idx) for k in range(3)]

    def place(end):
        if end["strategy"] == "CUBE":
            return centroid(groups[end["cube_name"]])
        if end["strategy"] == "MEAN":
            return centroid(end["vertex_indices"])
        raise ValueError(end["strategy"])

    rest, posed, order = {}, {}, []
    pending = list(rig)
    while pending:
        for name in list(pending):
            parent = rig[name].get("parent") or None
            if parent is None or parent in rest:
                b = rig[name]
                rest[name] = bone_matrix(place(b["head"]), place(b["tail"]), b["roll"])
                basis = euler_xyz(tpose.get(name, [0, 0, 0]))
                if parent is None:
                    posed[name] = mat_mul(rest[name], basis)
                else:
                    local = mat_mul(inverse_rigid(rest[parent]), rest[name])
                    posed[name] = mat_mul(mat_mul(posed[parent], local), basis)
                order.append(name)
                pending.remove(name)
    skin = {n: mat_mul(posed[n], inverse_rigid(rest[n])) for n in rig}
    lists = [[] for _ in range(nv)]
    for bone, wl in weights.items():
        for v, w in wl:
            lists[v].append((bone, w))
    body = sorted(groups["body"])
    out = []
    for v in body:
        total = sum(w for _, w in lists[v])
        p = [0.0, 0.0, 0.0]
        for bone, w in lists[v]:
            q = mat_vec(skin[bone], bl[v])
            for k in range(3):
                p[k] += q[k] * w / total
        out.append(p)
    heads = {n: [posed[n][i][3] for i in range(3)] for n in rig}
    # Avatar frame, mm: (x, z, -y) of Blender's, feet on y = 0, x = z = 0 below the Hips head.
    to_av = lambda p: [p[0], p[2], -p[1]]
    hips = to_av(heads["Hips"])
    floor = min(to_av(p)[1] for p in out)
    origin = [hips[0], floor, hips[2]]
    fix = lambda p: [100.0 * (c - o) for c, o in zip(to_av(p), origin)]
    verts = [fix(p) for p in out]
    new = {v: k for k, v in enumerate(body)}
    tris = []
    for f in faces:
        f = [new[i] for i in f]
        for k in range(1, len(f) - 1):
            tris.append((f[0], f[k], f[k + 1]))
    # Outward normals: MakeHuman's faces wind clockwise in this frame if the volume is negative.
    vol = sum(
        sum(verts[a][(i + 1) % 3] * verts[b][(i + 2) % 3] * verts[c][i] for i in range(3))
        - sum(verts[a][(i + 2) % 3] * verts[b][(i + 1) % 3] * verts[c][i] for i in range(3))
        for a, b, c in tris[:: max(1, len(tris) // 4000)]
    )
    if vol < 0:
        tris = [(a, c, b) for a, b, c in tris]
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(tris)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(os.path.join(folder, "mesh.ply"), "wb") as f:
        f.write(header.encode())
        for p in verts:
            f.write(struct.pack("<3f", *p))
        for t in tris:
            f.write(struct.pack("<B3i", 3, *t))
    for name, table in (("joints.csv", EVAL), ("skeleton.csv", SKELETON)):
        with open(os.path.join(folder, name), "w") as f:
            f.write("joint;x;y;z\n")
            for j, bone in table:
                p = fix(heads[bone])
                f.write(f"{j};{p[0]:.3f};{p[1]:.3f};{p[2]:.3f}\n")
    h = max(p[1] for p in verts)
    print(f"{folder}: height {h:.1f} mm, {len(verts)} vertices")


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    base = read_base()
    rig = json.load(open(os.path.join(MH, "rigs/standard/rig.cmu_mb.json")))
    weights = json.load(open(os.path.join(MH, "rigs/standard/weights.cmu_mb.json")))["weights"]
    tpose = json.load(open(os.path.join(MH, "poses/cmu_mb_fk/t-pose.json")))["bone_rotations"]
    for folder in sys.argv[1:]:
        pose(folder, base, rig, weights, tpose)


if __name__ == "__main__":
    main()
