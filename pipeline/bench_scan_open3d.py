#!/usr/bin/env python3
"""The Open3D peer of `avatar scan`, for pipeline/bench-scan.

Open3D's own best pipeline for a four-view turning scan, as issue 5 describes it:

1. per view, a robust per-pixel average of the N depth frames (median of the valid readings,
   then the mean of the readings within a band around it; numpy);
2. a point cloud per view, the floor found by RANSAC (segment_plane) and removed with the back
   wall and everything beyond the subject, DBSCAN to keep the subject's cluster;
3. multi-scale point-to-plane ICP (20, 10, 5 mm) of each view against the views registered so
   far, started from the nominal turn about the vertical (the floor normal) through the subject's
   centre, both turn directions tried and the lower residual kept, then one refinement pass of
   every view against all the others;
4. TSDF integration of the masked, averaged depth maps (and colours) in a
   t.geometry.VoxelBlockGrid (the legacy ScalableTSDFVolume extracts nothing in open3d 0.20),
   point cloud extraction with normals;
5. screened Poisson reconstruction with density trimming.

Everything is in the view-0 camera frame (mm), like groundTruth.ply. Writes OUT.ply and a JSON
(OUT with .json) with the estimated turns, ICP residuals and timings.

Usage: bench_scan_open3d.py SCAN -o OUT.ply [--voxel 4] [--poisson-depth 9] [--trim 0.03]
"""

import argparse
import glob
import json
import os
import sys
import time

import numpy as np
import open3d as o3d

T0 = time.perf_counter()


def read_calib(path):
    """fx, fy, cx, cy, width, height from a formats.md calib file (defaults when missing)."""
    k = dict(fx=575.816, fy=575.816, cx=320.0, cy=240.0, width=640, height=480, unit=1.0)
    if not os.path.exists(path):
        return k
    section, values = None, {}
    for line in open(path, encoding="utf-8"):
        line = line.strip()
        if line.startswith("%"):
            section = line
            values.setdefault(section, [])
            continue
        if section and line:
            values[section].append(float(line))
    if len(values.get("%I", [])) >= 9:
        i = values["%I"]
        k.update(fx=i[0], cx=i[2], fy=i[4], cy=i[5])
    if values.get("%Width"):
        k["width"] = int(values["%Width"][0])
    if values.get("%Height"):
        k["height"] = int(values["%Height"][0])
    if values.get("%UNIT"):
        k["unit"] = values["%UNIT"][0]
    return k


def read_stack(folder):
    files = sorted(glob.glob(os.path.join(folder, "*.png")))
    if not files:
        sys.exit(f"{folder}: no frames")
    return np.stack([np.asarray(o3d.io.read_image(f)) for f in files])


def fuse_depth(stack, band_sigmas=2.5, min_band=3.0, min_valid_fraction=0.25):
    """Per-pixel robust mean (depth counts, 0 = no reading) of a (N, H, W) uint16 depth stack:
    the median of the valid readings, then the mean of the readings within band_sigmas robust
    standard deviations (from the interquartile range, at least min_band counts) of it. Pixels
    with fewer than min_valid_fraction of the frames valid are dropped."""
    n_frames, h, w = stack.shape
    missing = np.iinfo(np.uint16).max
    s = np.where(stack > 0, stack, missing).reshape(n_frames, -1).T.copy()  # (pixels, frames)
    s.sort(axis=1)
    n = (s < missing).sum(1)
    rows = np.arange(len(s))
    nn = np.maximum(n, 1)
    med = 0.5 * (s[rows, (nn - 1) // 2].astype(np.float32) + s[rows, nn // 2])
    iqr = s[rows, np.minimum((3 * nn) // 4, n_frames - 1)].astype(np.float32) - s[rows, nn // 4]
    band = np.maximum(band_sigmas * np.clip(iqr, 0, None) / 1.349, min_band)
    d = s.astype(np.float32)
    inb = (s < missing) & (np.abs(d - med[:, None]) <= band[:, None])
    cnt = inb.sum(1)
    mean = np.where(inb, d, 0.0).sum(1) / np.maximum(cnt, 1)
    ok = (n >= max(2, int(np.ceil(min_valid_fraction * n_frames)))) & (cnt > 0)
    return np.where(ok, mean, 0.0).astype(np.float32).reshape(h, w)


def backproject(depth, k):
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth
    m = z > 0
    x = (u[m] - k["cx"]) * z[m] / k["fx"]
    y = (v[m] - k["cy"]) * z[m] / k["fy"]
    return np.stack([x, y, z[m]], 1).astype(np.float64), m


def to_pcd(points):
    p = o3d.geometry.PointCloud()
    p.points = o3d.utility.Vector3dVector(points)
    return p


def fit_floor(points):
    """The floor plane (unit normal pointing up, i.e. towards the camera side; offset) by RANSAC
    on a down-sampled cloud: the first plane whose normal is within 35 degrees of the image's
    up direction (-Y in the camera frame). Also returns the other big planes (the back wall)."""
    pcd = to_pcd(points).voxel_down_sample(15.0)
    rest = pcd
    floor, others = None, []
    for _ in range(4):
        if len(rest.points) < 500:
            break
        plane, inl = rest.segment_plane(distance_threshold=12.0, ransac_n=3, num_iterations=400)
        n = np.array(plane[:3])
        d = plane[3] / np.linalg.norm(n)
        n = n / np.linalg.norm(n)
        if n[1] > 0:  # make it point to -Y (up in the image) / towards the camera
            n, d = -n, -d
        if len(inl) < 0.03 * len(pcd.points):
            break
        pts = np.asarray(rest.points)[inl]
        # Least-squares refinement on the inliers.
        c = pts.mean(0)
        _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
        n2 = vt[2] * np.sign(vt[2] @ n)
        n, d = n2, -n2 @ c
        if floor is None and n[1] < -np.cos(np.radians(35)):
            floor = (n, d)
        else:
            others.append((n, d))
        rest = rest.select_by_index(inl, invert=True)
        if floor is not None and others:
            break
    if floor is None:
        sys.exit("no floor plane found")
    return floor, others


def segment_person(points, floor, walls, floor_margin=15.0):
    """Mask of the subject's points: above the floor, in front of the walls, DBSCAN cluster."""
    n, d = floor
    h = points @ n + d
    keep = h > floor_margin
    for wn, wd in walls:
        # Distance towards the camera from the wall plane (camera side positive).
        s = np.sign(wd) if wd != 0 else 1.0
        keep &= (points @ wn + wd) * s > 60.0
    idx = np.nonzero(keep)[0]
    pcd = to_pcd(points[idx])
    down, _, traces = pcd.voxel_down_sample_and_trace(10.0, pcd.get_min_bound(),
                                                      pcd.get_max_bound())
    labels = np.array(down.cluster_dbscan(eps=30.0, min_points=8))
    if labels.max() < 0:
        sys.exit("no subject found")
    # The largest cluster, preferring the nearest of the big ones.
    dp = np.asarray(down.points)
    best, best_score = None, None
    sizes = np.bincount(labels[labels >= 0])
    for lab in np.argsort(-sizes)[:5]:
        if sizes[lab] < 0.2 * sizes.max():
            continue
        z = np.median(dp[labels == lab, 2])
        score = (sizes[lab] / sizes.max()) - z / 10000.0
        if best_score is None or score > best_score:
            best, best_score = lab, score
    # Parts that occlusion and the missing grazing readings cut off the main cluster (the head
    # behind an arm pointing at the camera in a side view, that arm's hand, the far foot) are
    # kept when they are within 400 mm of what is kept, growing from the main cluster.
    from scipy.spatial import cKDTree

    keep_labels = [best]
    pending = [lab for lab in range(labels.max() + 1) if lab != best]
    grown = True
    while grown and pending:
        grown = False
        tree = cKDTree(dp[np.isin(labels, keep_labels)])
        for lab in list(pending):
            if tree.query(dp[labels == lab], distance_upper_bound=400.0)[0].min() < 400.0:
                keep_labels.append(lab)
                pending.remove(lab)
                grown = True
    cl = np.nonzero(np.isin(labels, keep_labels))[0]
    # Depth band around the subject.
    zc = dp[cl, 2]
    lo, hi = np.percentile(zc, 1) - 400.0, np.percentile(zc, 99) + 400.0
    mask = np.zeros(len(points), bool)
    sel = [np.asarray(traces[i]) for i in cl]
    sel = idx[np.concatenate(sel)]
    mask[sel] = True
    mask &= (points[:, 2] > lo) & (points[:, 2] < hi)
    return mask


def rotation_about(axis, angle_rad, centre):
    r = o3d.geometry.get_rotation_matrix_from_axis_angle(axis * angle_rad)
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = centre - r @ centre
    return t


def horizontal_frame(up):
    f = np.array([0.0, 0.0, 1.0])
    f = f - (f @ up) * up
    f /= np.linalg.norm(f)
    lat = np.cross(up, f)
    return f, lat


def estimate_axis(clouds, floor):
    """A point on the turning axis (on the floor). Lateral: the mean of the front and back
    views' torso centres. Depth: with f0, f2 the front-most torso depths of the front and back
    views and t the torso's thickness seen in the side views, the axis lies at (f0 + f2 + t) / 2,
    whatever the body's offset from it. The torso band (50-70% of the height) avoids the
    outstretched arms and the feet."""
    up, d = floor
    fwd, lat = horizontal_frame(up)
    stats = []
    for p in clouds:
        h = p @ up + d
        top = np.percentile(h, 99.9)
        band = p[(h > 0.5 * top) & (h < 0.7 * top)]
        if len(band) < 50:
            band = p
        l, f = band @ lat, band @ fwd
        l_lo, l_hi = np.percentile(l, [1, 99])
        stats.append(((l_lo + l_hi) / 2, l_hi - l_lo, np.percentile(f, 2)))
    if len(clouds) >= 4:
        a_lat = (stats[0][0] + stats[2][0]) / 2
        a_fwd = (stats[0][2] + stats[2][2] + (stats[1][1] + stats[3][1]) / 2) / 2
    else:
        a_lat, a_fwd = stats[0][0], stats[0][2] + 120.0
    c = a_lat * lat + a_fwd * fwd
    return c - (c @ up + d) * up


def preprocess(points, voxel):
    p = to_pcd(points).voxel_down_sample(voxel)
    p.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    p.orient_normals_towards_camera_location(np.zeros(3))
    return p


SCALES = ((20.0, 60.0, 30), (10.0, 25.0, 30), (5.0, 12.0, 40))


def icp_multiscale(src_levels, tgt_levels, init, scales=SCALES):
    t = init
    res = None
    for (voxel, dist, iters), s, g in zip(scales, src_levels, tgt_levels):
        est = o3d.pipelines.registration.TransformationEstimationPointToPlane(
            o3d.pipelines.registration.TukeyLoss(k=dist / 2))
        res = o3d.pipelines.registration.registration_icp(
            s, g, dist, t, est,
            o3d.pipelines.registration.ICPConvergenceCriteria(
                relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=iters))
        t = res.transformation
    return res


def merged_levels(levels_list, transforms):
    out = []
    for li in range(len(SCALES)):
        m = o3d.geometry.PointCloud()
        for levels, t in zip(levels_list, transforms):
            c = o3d.geometry.PointCloud(levels[li])
            c.transform(t)
            m += c
        out.append(m)
    return out


def turn_of(t, up):
    """The subject's turn (degrees, to its left = counter-clockwise seen from above = positive
    about the up axis) of the view whose view->view0 transform is t."""
    r = t[:3, :3].T  # view0 -> view k: the subject's turn
    f, lat = horizontal_frame(up)
    v = r @ f
    return float(np.degrees(np.arctan2(np.cross(f, v) @ up, v @ f))) % 360.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("scan")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--voxel", type=float, default=3.0, help="TSDF voxel size, mm")
    ap.add_argument("--trunc", type=float, default=6.0, help="TSDF truncation, in voxels")
    ap.add_argument("--poisson-depth", type=int, default=8)
    ap.add_argument("--trim", type=float, default=0.02,
                    help="drop Poisson vertices below this density quantile")
    ap.add_argument("--turn", type=float, default=90.0, help="nominal turn between views, deg")
    ap.add_argument("--no-color", action="store_true")
    ap.add_argument("--blocks", type=int, default=6000, help="TSDF voxel blocks to allocate")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--bilateral", type=float, default=0.0,
                    help="bilateral filter of the averaged depth: value sigma, mm (0: off)")
    ap.add_argument("--linear-fit", type=int, default=1)
    ap.add_argument("--samples-per-node", type=float, default=1.5)
    ap.add_argument("--point-weight", type=float, default=2.0)
    ap.add_argument("--weight-threshold", type=float, default=0.5)
    ap.add_argument("--no-refine", action="store_true")
    args = ap.parse_args()
    o3d.utility.random.seed(1)
    timings = {}
    t = time.perf_counter()

    def lap(name):
        nonlocal t
        now = time.perf_counter()
        timings[name] = round(now - t, 3)
        t = now

    k = read_calib(os.path.join(args.scan, "depth.calib"))
    views = sorted(glob.glob(os.path.join(args.scan, "view[0-9]*")),
                   key=lambda p: int(os.path.basename(p)[4:]))
    depths, colors = [], []
    for v in views:
        dm = fuse_depth(read_stack(os.path.join(v, "depth"))) * np.float32(k["unit"])
        if args.bilateral > 0:
            # Edge-preserving smoothing of the averaged map (open3d's bilateral filter).
            img = o3d.t.geometry.Image(o3d.core.Tensor(dm))
            f = img.filter_bilateral(kernel_size=5, value_sigma=args.bilateral,
                                     dist_sigma=1.5).as_tensor().numpy()
            dm = np.where(dm > 0, f.reshape(dm.shape), 0.0).astype(np.float32)
        depths.append(dm)
        if not args.no_color:
            cf = sorted(glob.glob(os.path.join(v, "color", "*.png")) +
                        glob.glob(os.path.join(v, "color", "*.jpg")))
            colors.append(np.asarray(o3d.io.read_image(cf[0])) if cf else None)
    lap("load_and_average")

    clouds, masks = [], []
    for dm in depths:
        pts, m = backproject(dm, k)
        clouds.append(pts)
        masks.append(m)
    floor, walls = fit_floor(clouds[0])
    person = []
    for i, pts in enumerate(clouds):
        sel = segment_person(pts, floor, walls)
        person.append(pts[sel])
        # Mask the depth map to the subject for TSDF integration.
        full = np.zeros(depths[i].shape, bool)
        full[masks[i]] = sel
        depths[i] = np.where(full, depths[i], 0.0).astype(np.float32)
    up = floor[0]
    centre = estimate_axis(person, floor)
    lap("segment")

    levels = [[preprocess(p, s[0]) for s in SCALES] for p in person]
    nv = len(person)
    transforms = [np.eye(4)] * nv
    results = [None] * nv
    done = [0]

    def register(i, sign, targets, first=0, last=len(SCALES), init=None):
        tgt = merged_levels([levels[j] for j in targets], [transforms[j] for j in targets])
        if init is None:
            # view i -> view 0 undoes the subject's turn of i * turn degrees.
            init = rotation_about(up, -sign * np.radians(i * args.turn), centre)
        return icp_multiscale(levels[i][first:last], tgt[first:last], init, SCALES[first:last])

    # The turn direction, one for the whole scan: both tried on the side views (each against
    # the front view, on the two coarse levels), the lower mean residual kept.
    sides = [i for i in (1, 3) if i < nv]
    cands = []
    for sign in (1.0, -1.0):
        rs = [register(i, sign, [0], last=2) for i in sides]
        score = np.mean([r.inlier_rmse for r in rs]) if rs else 0.0
        fit = np.mean([r.fitness for r in rs]) if rs else 1.0
        cands.append((score, fit, sign, rs))
        if args.verbose:
            print(f"turn sign {sign:+.0f}: mean rmse {score:.2f} mean fitness {fit:.3f} turns "
                  + " ".join(f"{turn_of(r.transformation, up):.2f}" for r in rs), file=sys.stderr)
    best_fit = max(c[1] for c in cands)
    score, fit, sign, rs = min((c for c in cands if c[1] >= 0.7 * best_fit), key=lambda c: c[0])
    for i, r in zip(sides, rs):
        r = register(i, sign, [0], first=2, init=r.transformation)
        transforms[i], results[i] = r.transformation, r
        done.append(i)
    # The registered side views give the axis better than the silhouettes did: the fixed
    # line of each view's rigid motion, (I - R) c = t in the horizontal plane.
    fixed = []
    for i in sides:
        r, tr = transforms[i][:3, :3], transforms[i][:3, 3]
        a = np.vstack([np.eye(3) - r, up[None]])
        b = np.concatenate([tr, [-floor[1]]])
        fixed.append(np.linalg.lstsq(a, b, rcond=None)[0])
    if fixed:
        if args.verbose:
            print(f"axis from silhouettes {np.round(centre, 1)}, from the side views "
                  + " ".join(str(np.round(f, 1)) for f in fixed), file=sys.stderr)
        centre = np.mean(fixed, 0)
    order = sides + [i for i in range(2, nv) if i not in sides]
    for i in order:
        if i in done:
            continue
        r = register(i, sign, list(done))
        transforms[i], results[i] = r.transformation, r
        done.append(i)
    if not args.no_refine:
        for i in order:
            others = [j for j in range(nv) if j != i]
            tgt = merged_levels([levels[j] for j in others], [transforms[j] for j in others])
            r = icp_multiscale(levels[i][1:], tgt[1:], transforms[i])
            if r.fitness > 0.5 * results[i].fitness:
                transforms[i] = r.transformation
                results[i] = r
    lap("register")

    dev = o3d.core.Device("CPU:0")
    use_color = not args.no_color and all(c is not None for c in colors)
    names = ("tsdf", "weight", "color") if use_color else ("tsdf", "weight")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=names,
        attr_dtypes=(o3d.core.float32,) * len(names),
        attr_channels=((1), (1), (3))[:len(names)],
        voxel_size=args.voxel, block_resolution=16, block_count=args.blocks, device=dev)
    intr = o3d.core.Tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]],
                           o3d.core.float64)
    for i in range(nv):
        extr = o3d.core.Tensor(np.linalg.inv(transforms[i]), o3d.core.float64)
        dimg = o3d.t.geometry.Image(o3d.core.Tensor(depths[i]))
        coords = vbg.compute_unique_block_coordinates(dimg, intr, extr, 1.0, 6000.0,
                                                      args.trunc)
        if use_color:
            cimg = o3d.t.geometry.Image(
                o3d.core.Tensor(np.ascontiguousarray(colors[i].astype(np.float32) / 255.0)))
            vbg.integrate(coords, dimg, cimg, intr, intr, extr, 1.0, 6000.0, args.trunc)
        else:
            vbg.integrate(coords, dimg, intr, extr, 1.0, 6000.0, args.trunc)
    pcd_t = vbg.extract_point_cloud(weight_threshold=args.weight_threshold)
    pcd = pcd_t.to_legacy()
    lap("tsdf")

    if not pcd.has_normals():
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=15.0, max_nn=30))
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=args.poisson_depth, scale=1.1, linear_fit=args.linear_fit, n_threads=-1,
        samples_per_node=args.samples_per_node, point_weight=args.point_weight)
    dens = np.asarray(dens)
    if args.trim > 0:
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, args.trim))
    # Nothing below the floor.
    v = np.asarray(mesh.vertices)
    below = (v @ up + floor[1]) < 0
    if below.any():
        mesh.remove_vertices_by_mask(below)
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    lap("poisson")

    o3d.io.write_triangle_mesh(args.output, mesh, write_ascii=False)
    lap("write")
    timings["total"] = round(time.perf_counter() - T0, 3)
    out = {
        "pipeline": "open3d " + o3d.__version__,
        "views": [
            {"turn_deg": 0.0 if i == 0 else turn_of(transforms[i], up),
             "icp_rms_mm": 0.0 if results[i] is None else float(results[i].inlier_rmse),
             "icp_fitness": 1.0 if results[i] is None else float(results[i].fitness),
             "view_to_view0_camera": [float(x) for x in transforms[i].reshape(-1)]}
            for i in range(nv)
        ],
        "floor_normal": [float(x) for x in up],
        "axis_point": [float(x) for x in centre],
        "voxel_mm": args.voxel,
        "tsdf_points": len(pcd.points),
        "vertices": len(mesh.vertices),
        "triangles": len(mesh.triangles),
        "timings_s": timings,
    }
    with open(os.path.splitext(args.output)[0] + ".json", "w", encoding="utf-8") as f:
        json.dump(out, f, indent=1)
    print(json.dumps({"turns": [round(v["turn_deg"], 3) for v in out["views"]],
                      "timings_s": timings}))


if __name__ == "__main__":
    main()
