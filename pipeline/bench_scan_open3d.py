#!/usr/bin/env python3
"""The Open3D peer of `avatar scan`, for pipeline/bench-scan.

Open3D's own best pipeline for a four-view turning scan, as issue 5 describes it:

1. per view, a robust per-pixel average of the N depth frames (median of the valid readings,
   then the mean of the readings within a band around it; numpy);
2. a point cloud per view, the floor found by RANSAC (segment_plane) and removed with the back
   wall and everything beyond the subject, DBSCAN to keep the subject's cluster;
3. registration of the views, by default (--global) with no initial guess: FPFH features of
   each view's subject (15 mm voxel), RANSAC on the feature matches between consecutive views
   and from the last back to the first (restricted to turns a person standing on the floor can
   make, see register_global), each refined by multi-scale point-to-plane ICP (20, 10, 5 mm),
   then the multiway pose graph (loop closure uncertain) optimised by Levenberg-Marquardt;
   with --nominal (the pipeline before the subject was allowed to turn off the mark): ICP of
   each view against the views registered so far, started from the nominal turn about the
   vertical (the floor normal) through the subject's centre, both turn directions tried and the
   lower residual kept, then one refinement pass of every view against all the others;
4. TSDF integration of the masked, averaged depth maps (and colours) in a
   t.geometry.VoxelBlockGrid (the legacy ScalableTSDFVolume extracts nothing in open3d 0.20),
   point cloud extraction with normals;
5. screened Poisson reconstruction with density trimming.

Everything is in the view-0 camera frame (mm), like groundTruth.ply. Writes OUT.ply and a JSON
(OUT with .json) with the estimated turns, ICP residuals, the pose graph's edges and timings.

Usage: bench_scan_open3d.py SCAN -o OUT.ply [--nominal] [--global-method ransac|fgr]
                            [--voxel 4] [--poisson-depth 9] [--trim 0.03]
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


class Features:
    """One view as the global registration sees it: the subject's cloud at the feature voxel,
    its FPFH features (one row a point) and each normal's azimuth about the vertical and its
    vertical component."""

    def __init__(self, points, voxel, up):
        self.pcd = preprocess(points, voxel)
        self.fpfh = o3d.pipelines.registration.compute_fpfh_feature(
            self.pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel, max_nn=100))
        self.rows = np.asarray(self.fpfh.data).T
        n = np.asarray(self.pcd.normals)
        f, lat = horizontal_frame(up)
        self.azimuth = np.arctan2(n @ lat, n @ f)
        self.vertical = n @ up
        self._tree = None

    def tree(self):
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.rows)
        return self._tree


def wrap_rad(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def turn_matches(src, tgt, alpha, tol, knn=10):
    """FPFH correspondences src -> tgt that a turn of `alpha` (radians about the vertical) could
    make: per source point, the nearest of its knn feature neighbours whose normal the turn
    carries within `tol` of the target's (the azimuth; nearly vertical normals, whose azimuth
    means nothing, only by their vertical component)."""
    _, nb = tgt.tree().query(src.rows, k=knn)
    nb = nb.reshape(len(src.rows), knn)
    d_az = np.abs(wrap_rad(tgt.azimuth[nb] - src.azimuth[:, None] - alpha))
    flat = (np.sqrt(np.clip(1 - src.vertical ** 2, 0, 1))[:, None]
            * np.sqrt(np.clip(1 - tgt.vertical[nb] ** 2, 0, 1))) < 0.1
    ok = ((d_az < tol) | flat) & (np.abs(src.vertical[:, None] - tgt.vertical[nb]) < 0.3)
    first = np.where(ok.any(1), ok.argmax(1), -1)
    rows = np.nonzero(first >= 0)[0]
    return np.stack([rows, nb[rows, first[rows]]], 1).astype(np.int32)


def feature_registration(src, tgt, voxel, method, corr=None):
    """Open3D's global registration of src onto tgt, no initial guess: RANSAC (the global
    registration tutorial's settings) or fast global registration, on the given FPFH
    correspondences, or (corr None) on the plain mutual feature matches."""
    reg = o3d.pipelines.registration
    dist = 1.5 * voxel
    if method == "fgr":
        option = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=0.5 * voxel)
        if corr is None:
            return reg.registration_fgr_based_on_feature_matching(
                src.pcd, tgt.pcd, src.fpfh, tgt.fpfh, option)
        return reg.registration_fgr_based_on_correspondence(
            src.pcd, tgt.pcd, o3d.utility.Vector2iVector(corr), option)
    est = reg.TransformationEstimationPointToPoint(False)
    checkers = [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(dist)]
    if corr is None:
        return reg.registration_ransac_based_on_feature_matching(
            src.pcd, tgt.pcd, src.fpfh, tgt.fpfh, True, dist, est, 3, checkers,
            reg.RANSACConvergenceCriteria(100000, 0.999))
    return reg.registration_ransac_based_on_correspondence(
        src.pcd, tgt.pcd, o3d.utility.Vector2iVector(corr), dist, est, 3, checkers,
        reg.RANSACConvergenceCriteria(10000, 0.999))


def tilt_deg(t, up):
    return float(np.degrees(np.arccos(np.clip(t[:3, :3] @ up @ up, -1.0, 1.0))))


def turn_of(t, up):
    """The subject's turn (degrees, to its left = counter-clockwise seen from above = positive
    about the up axis) of the view whose view->view0 transform is t."""
    r = t[:3, :3].T  # view0 -> view k: the subject's turn
    f, lat = horizontal_frame(up)
    v = r @ f
    return float(np.degrees(np.arctan2(np.cross(f, v) @ up, v @ f))) % 360.0


def side_views(nv):
    return [i for i in (1, 3) if i < nv]


def axis_from_motions(transforms, up, floor, views, fallback):
    """The turning axis (a point on it, on the floor) from registered views: the fixed line of
    each view's rigid motion, (I - R) c = t in the horizontal plane. With the subject stepping
    off the spot between views there is no one axis, and this is only reported."""
    fixed = []
    for i in views:
        r, tr = transforms[i][:3, :3], transforms[i][:3, 3]
        a = np.vstack([np.eye(3) - r, up[None]])
        b = np.concatenate([tr, [-floor[1]]])
        fixed.append(np.linalg.lstsq(a, b, rcond=None)[0])
    return np.mean(fixed, 0) if fixed else fallback


def register_nominal(levels, up, floor, centre, args):
    """--nominal: each view's ICP started from the nominal turn (args.turn degrees a view)
    about the vertical through the subject's centre. Fails when the subject turns 100 degrees
    or steps off the spot by several centimetres: ICP from 10+ degrees off settles in the
    nearest local minimum."""
    nv = len(levels)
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
    sides = side_views(nv)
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
    # The registered side views give the axis better than the silhouettes did.
    fixed = axis_from_motions(transforms, up, floor, sides, centre)
    if args.verbose:
        print(f"axis from silhouettes {np.round(centre, 1)}, from the side views "
              f"{np.round(fixed, 1)}", file=sys.stderr)
    centre = fixed
    for i in sides + [i for i in range(2, nv) if i not in sides]:
        if i in done:
            continue
        r = register(i, sign, list(done))
        transforms[i], results[i] = r.transformation, r
        done.append(i)
    return transforms, results, centre


def register_global(levels, person, up, args):
    """The default: Open3D's global registration, no initial guess. Each consecutive pair of
    views and the last back to the first are registered by FPFH feature matching (RANSAC or
    FGR) and refined by the multi-scale point-to-plane ICP; then Open3D's multiway pose graph
    (the odometry edges certain, the loop closure uncertain, as its multiway registration
    tutorial has it) is optimised by Levenberg-Marquardt, which spreads the loop's residual
    over the edges.

    Plain feature matching (--turn-window 0) fails on a body: two partial views of a person a
    quarter turn apart share little, and a side view laid on the mirror image of the back view
    (a turn some 190 degrees off) overlaps more than the true fit does (ICP fitness 0.56 against
    0.35 on M1, seed 1, turn error 10 degrees, step 60 mm). So, as `avatar scan` does, the
    matching only looks where a person standing on the floor can have turned: the turn
    direction is chosen once for the scan (both tried on the two pairs with view 0), the
    feature correspondences are restricted to those whose normals a turn of 60, 90 or 120
    degrees (each +- 30) carries onto each other, RANSAC runs on each set, and of the
    ICP-refined results those tilted less than --max-tilt off the vertical and turned within
    --turn +- --turn-window are kept (see best() for the choice among them)."""
    reg = o3d.pipelines.registration
    nv = len(levels)
    fv = args.feature_voxel
    feats = [Features(p, fv, up) for p in person]
    fine_dist = SCALES[-1][1]
    window = np.radians(args.turn_window)

    def candidates(s, t, sign):
        """(valid, ICP result, feature result, turn of s against t in degrees) per hypothesis."""
        out, seen = [], []
        bins = (None,) if window == 0 else (60.0, 90.0, 120.0)
        for c in bins:
            corr = None if c is None else turn_matches(
                feats[s], feats[t], sign * np.radians(c * args.turn / 90.0), np.radians(30.0))
            if corr is not None and len(corr) < 10:
                continue
            g = feature_registration(feats[s], feats[t], fv, args.global_method, corr)
            # Two bins that found the same hypothesis need one ICP.
            # (ICP converges from 10 degrees and 60 mm off.)
            if any(np.linalg.norm(g.transformation[:3, 3] - h[:3, 3]) < 60.0 and
                   abs(wrap_rad(np.radians(turn_of(g.transformation @ np.linalg.inv(h), up))))
                   < np.radians(10.0) for h in seen):
                continue
            seen.append(g.transformation)
            # The two coarse ICP levels judge a hypothesis; the chosen one gets the fine level.
            r = icp_multiscale(levels[s][:2], levels[t][:2], g.transformation, SCALES[:2])
            turn = turn_of(r.transformation, up)
            # The turn of view s against view t: the subject turned sign * args.turn from s
            # to t, so s is at -sign * args.turn from t.
            off = abs(wrap_rad(np.radians(turn + sign * args.turn)))
            valid = window == 0 or (tilt_deg(r.transformation, up) <= args.max_tilt
                                    and off <= window)
            out.append((valid, r, g, turn))
            if args.verbose:
                print(f"  {s}->{t} sign {sign:+d} bin {c}: {0 if corr is None else len(corr)} "
                      f"matches, {args.global_method} turn {turn_of(g.transformation, up):.1f} "
                      f"fitness {g.fitness:.3f}; ICP turn {turn:.1f} tilt "
                      f"{tilt_deg(r.transformation, up):.1f} fitness {r.fitness:.3f} rmse "
                      f"{r.inlier_rmse:.2f}{'' if valid else ' (rejected)'}", file=sys.stderr)
        return out

    def best(cands):
        """As the nominal path chooses the turn direction: of the kept hypotheses fitting at
        least 0.7 of the best one's overlap, the lowest ICP residual (a mirror-image fit of a
        body can overlap more than the true one, but never as closely)."""
        pool = [c for c in cands if c[0]] or cands
        if not pool:
            return None
        top = max(c[1].fitness for c in pool)
        return min((c for c in pool if c[1].fitness >= 0.7 * top),
                   key=lambda c: c[1].inlier_rmse)

    pairs = [(i, i + 1) for i in range(nv - 1)]
    if nv > 2:
        pairs.append((nv - 1, 0))
    # The turn direction, one for the whole scan, from the two pairs with view 0 (as the
    # nominal path tries it on the side views): the lower mean residual of their best kept
    # hypotheses, a direction with a pair lacking any losing.
    probe = [pr for pr in ((0, 1), (nv - 1, 0)) if pr in pairs]
    tried = {}
    for sg in ((1, -1) if window > 0 else (1,)):
        tried[sg] = {pr: candidates(*pr, sg) for pr in probe}

    def direction_score(sg):
        picks = [best(tried[sg][pr]) for pr in probe]
        return (not all(p is not None and p[0] for p in picks),
                np.mean([p[1].inlier_rmse for p in picks if p is not None] or [np.inf]))

    sign = min(tried, key=direction_score)
    chosen = {}
    for s, t in pairs:
        c = best(tried[sign][(s, t)] if (s, t) in probe else candidates(s, t, sign))
        if c is not None:
            r = icp_multiscale(levels[s][2:], levels[t][2:], c[1].transformation, SCALES[2:])
            c = (c[0], r, c[2], turn_of(r.transformation, up))
        chosen[(s, t)] = c

    # Pose graph. The node poses map each view into view 0: pose_t = pose_s @ inv(T_s->t),
    # walked along the kept edges from view 0 (so an edge with no hypothesis within the
    # window, which is left out, does not break the chain when the loop closure holds).
    kept = [(s, t) for (s, t) in pairs if chosen[(s, t)] is not None and chosen[(s, t)][0]]
    if len(kept) < len(pairs):
        print("global registration: no hypothesis within the turn window for "
              + ", ".join(f"{s}->{t}" for s, t in pairs if (s, t) not in kept)
              + "; left out of the pose graph", file=sys.stderr)
    poses = {0: np.eye(4)}
    grown = True
    while grown:
        grown = False
        for s, t in kept:
            tr = chosen[(s, t)][1].transformation
            if s in poses and t not in poses:
                poses[t] = poses[s] @ np.linalg.inv(tr)
                grown = True
            elif t in poses and s not in poses:
                poses[s] = poses[t] @ tr
                grown = True
    for i in range(nv):
        if i not in poses:
            # Cut off from view 0 by rejected edges: the best rejected hypothesis into it.
            print(f"global registration: view {i} placed by a hypothesis outside the window",
                  file=sys.stderr)
            if chosen[(i - 1, i)] is None:
                sys.exit(f"global registration: no hypothesis at all for view {i}")
            poses[i] = poses[i - 1] @ np.linalg.inv(chosen[(i - 1, i)][1].transformation)
            kept.append((i - 1, i))
    pg = reg.PoseGraph()
    for i in range(nv):
        pg.nodes.append(reg.PoseGraphNode(poses[i]))
    edges = []
    for s, t in kept:
        _, r, g, turn = chosen[(s, t)]
        info = reg.get_information_matrix_from_point_clouds(
            levels[s][-1], levels[t][-1], fine_dist, r.transformation)
        loop = t != s + 1
        pg.edges.append(reg.PoseGraphEdge(s, t, r.transformation, info, uncertain=loop))
        edges.append({"source": s, "target": t, "loop_closure": loop,
                      "global_fitness": float(g.fitness), "global_rms_mm": float(g.inlier_rmse),
                      "icp_fitness": float(r.fitness), "icp_rms_mm": float(r.inlier_rmse),
                      "turn_deg": turn})
    option = reg.GlobalOptimizationOption(max_correspondence_distance=fine_dist,
                                          edge_prune_threshold=0.25, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(pg, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)
    for e, pe in zip(edges, pg.edges):
        # The line process's confidence in an uncertain edge after the optimisation (1 kept,
        # 0 pruned).
        e["confidence"] = float(pe.confidence)
    # View 0 is the reference node; this only removes rounding.
    base = np.linalg.inv(np.asarray(pg.nodes[0].pose))
    transforms = [base @ np.asarray(n.pose) for n in pg.nodes]
    # Each view's residual: the ICP of the edge into it (view 0: none).
    results = [None] + [chosen[(i - 1, i)][1] if chosen.get((i - 1, i)) else None
                        for i in range(1, nv)]
    return transforms, results, edges


def refine(levels, transforms, results):
    """One refinement pass of every view against all the others (on the two fine levels),
    kept when it does not lose half the overlap."""
    nv = len(levels)
    sides = side_views(nv)
    for i in sides + [i for i in range(2, nv) if i not in sides]:
        others = [j for j in range(nv) if j != i]
        tgt = merged_levels([levels[j] for j in others], [transforms[j] for j in others])
        r = icp_multiscale(levels[i][1:], tgt[1:], transforms[i])
        if results[i] is None or r.fitness > 0.5 * results[i].fitness:
            transforms[i] = r.transformation
            results[i] = r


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
    # The final pass of every view against all the others: on by default after --nominal (it
    # mends the order the views were registered in), off after --global, where the pose graph
    # already balances the views and the pass made M1 (seed 7, unperturbed) worse, Chamfer mean
    # 1.42 mm against 1.34 mm.
    ap.add_argument("--refine", dest="refine", action="store_true", default=None,
                    help="the final pass of every view against all the others (default: "
                    "with --nominal only)")
    ap.add_argument("--no-refine", dest="refine", action="store_false")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--global", dest="nominal", action="store_false",
                      help="global registration: FPFH feature matching, ICP, multiway pose "
                      "graph (the default)")
    mode.add_argument("--nominal", dest="nominal", action="store_true",
                      help="ICP from the nominal turn (--turn) about the subject's axis")
    ap.set_defaults(nominal=False)
    ap.add_argument("--global-method", choices=("ransac", "fgr"), default="ransac",
                    help="feature matching of --global: RANSAC or fast global registration")
    ap.add_argument("--feature-voxel", type=float, default=15.0,
                    help="voxel of the clouds FPFH features are computed on, mm (radius 5x)")
    ap.add_argument("--turn-window", type=float, default=45.0,
                    help="--global keeps turns within --turn +- this (deg; 0: plain feature "
                    "matching, no window)")
    ap.add_argument("--max-tilt", type=float, default=5.0,
                    help="--global keeps motions tilted less than this off the vertical (deg)")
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
    if args.nominal:
        transforms, results, centre = register_nominal(levels, up, floor, centre, args)
        edges = None
    else:
        transforms, results, edges = register_global(levels, person, up, args)
        centre = axis_from_motions(transforms, up, floor, [i for i in (1, 3) if i < nv], centre)
    if args.refine if args.refine is not None else args.nominal:
        refine(levels, transforms, results)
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
        "registration": "nominal" if args.nominal else "global " + args.global_method,
        "refined": bool(args.refine if args.refine is not None else args.nominal),
        "pose_graph_edges": edges,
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
