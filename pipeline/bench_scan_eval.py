#!/usr/bin/env python3
"""Evaluation and report of pipeline/bench-scan.

  bench_scan_eval.py eval --gt SCAN/groundTruth.ply --mesh M.ply [--json M.json]
                          [--frame avatar|camera] [--time S] [--name NAME] [-o RESULT.json]
                          [--views SCAN/groundTruthViews.csv] [--seed N] [--perturbation TEXT]
      Symmetric Chamfer distance of the mesh to the true surface (both sampled uniformly at
      --density points per mm^2; exact point-to-triangle distances with open3d's
      RaycastingScene), its topology (boundary / non-manifold edges, orientation, components)
      and the turn-angle errors read from the JSON, against the true turns of --views (by
      default groundTruthViews.csv beside --gt; without one, the nominal 90, 180, 270). --frame
      avatar (ours): the mesh is in the avatar frame and the JSON's `avatar_to_view0_camera` (16
      numbers, row-major, mm) takes it to the view-0 camera frame of groundTruth.ply; --frame
      camera (the peer): it already is. --seed and --perturbation are only recorded, for the
      report.

  bench_scan_eval.py report --results DIR --command CMD [--doc docs/benchmarks.md]
                            [--section "## Scanning a person who turns off the mark"]
      Prints the table of every DIR/*.result.json (a row per preset, seed and pipeline) and
      rewrites the --section section of the doc (default `## Scanning`; the rest of the file is
      left as it is). A section the doc lacks is added at the end of its scanning part (after
      the last `## Scanning...` section).
"""

import argparse
import datetime
import glob
import json
import os
import platform
import subprocess
import sys
import textwrap

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from doc_section import replace_section  # noqa: E402

NOMINAL_TURN_DEG = 90.0


def load_mesh(path):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(path)
    if len(mesh.triangles) == 0:
        raise SystemExit(f"{path}: no triangles")
    return mesh


def topology(mesh):
    """Counts from the triangle list itself (open3d's is_watertight also runs an all-pairs
    self-intersection test, far too slow on a 500k-triangle mesh)."""
    t = np.asarray(mesh.triangles).astype(np.int64)
    nv = len(mesh.vertices)
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    lo = directed.min(1)
    hi = directed.max(1)
    key = lo * nv + hi
    uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    boundary = int((counts == 1).sum())
    non_manifold = int((counts > 2).sum())
    # Consistent orientation: the two faces of a manifold edge traverse it in opposite
    # directions, so the signed sum (+1 for lo->hi, -1 for hi->lo) is 0.
    sign = np.where(directed[:, 0] < directed[:, 1], 1, -1)
    ssum = np.zeros(len(uniq), np.int64)
    np.add.at(ssum, inv, sign)
    misoriented = int(((counts == 2) & (ssum != 0)).sum())
    labels, _, _ = mesh.cluster_connected_triangles()
    labels = np.asarray(labels)
    sizes = np.bincount(labels) if len(labels) else np.array([0])
    # Outward: the signed volume of a closed, outward-oriented mesh is positive.
    v = np.asarray(mesh.vertices)
    vol = float(np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6.0)
    return {
        "vertices": nv,
        "triangles": len(t),
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "misoriented_edges": misoriented,
        "vertex_manifold": bool(mesh.is_vertex_manifold()),
        "edge_manifold": bool(mesh.is_edge_manifold(allow_boundary_edges=True)),
        "components": int(len(sizes)),
        "largest_component_share": float(sizes.max() / max(1, len(t))),
        "watertight": boundary == 0 and non_manifold == 0,
        "signed_volume_l": vol / 1e6,
    }


def sample(mesh, density, seed):
    import open3d as o3d

    o3d.utility.random.seed(seed)
    n = max(10000, int(mesh.get_surface_area() * density))
    return np.asarray(mesh.sample_points_uniformly(number_of_points=n).points, np.float32)


def distances(points, mesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(points)).numpy()


def chamfer(mesh, gt, density):
    d_acc = distances(sample(mesh, density, 1), gt)  # ours -> truth: accuracy
    d_comp = distances(sample(gt, density, 2), mesh)  # truth -> ours: completeness
    both = np.concatenate([d_acc, d_comp])
    return {
        "chamfer_mean_mm": float(both.mean()),
        "chamfer_p95_mm": float(np.percentile(both, 95)),
        "accuracy_mean_mm": float(d_acc.mean()),
        "accuracy_p95_mm": float(np.percentile(d_acc, 95)),
        "completeness_mean_mm": float(d_comp.mean()),
        "completeness_p95_mm": float(np.percentile(d_comp, 95)),
        "samples": [len(d_acc), len(d_comp)],
    }


def wrap180(a):
    return (a + 180.0) % 360.0 - 180.0


def true_turns(path):
    """The true cumulative turns (deg, view 0 first) from `avatar synth scan`'s
    groundTruthViews.csv (`view;turn_deg;...`), or None when there is no such file."""
    if not path or not os.path.exists(path):
        return None
    turns = {}
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(";")
        col = header.index("turn_deg")
        for line in f:
            cells = line.strip().split(";")
            if len(cells) > col:
                turns[int(cells[0])] = float(cells[col])
    return [turns[k] for k in sorted(turns)]


def turn_errors(meta, truth=None):
    """Errors (deg) of views 1.. against the true turns (`truth`, cumulative from view 0, as
    groundTruthViews.csv has them; None: the nominal +90, +180, +270). turn_deg is the
    cumulative turn of the view from view 0, positive to the subject's left."""
    out = []
    for k, v in enumerate(meta.get("views", [])):
        if k == 0 or "turn_deg" not in v:
            continue
        true = truth[k] if truth is not None and k < len(truth) else NOMINAL_TURN_DEG * k
        out.append(float(wrap180(float(v["turn_deg"]) - true)))
    return out


def cmd_eval(args):
    import open3d as o3d

    gt = load_mesh(args.gt)
    mesh = load_mesh(args.mesh)
    meta = {}
    if args.json and os.path.exists(args.json):
        with open(args.json, encoding="utf-8") as f:
            meta = json.load(f)
    if args.frame == "avatar":
        m = meta.get("avatar_to_view0_camera")
        if not isinstance(m, list) or len(m) != 16:
            raise SystemExit(f"{args.json}: no avatar_to_view0_camera (16 numbers, row-major)")
        mesh.transform(np.array(m, float).reshape(4, 4))
    res = {"name": args.name, "mesh": args.mesh, "time_s": args.time, "cpu_s": args.cpu,
           "load_before": args.load, "seed": args.seed, "perturbation": args.perturbation}
    res.update(chamfer(mesh, gt, args.density))
    res.update(topology(mesh))
    views = args.views or os.path.join(os.path.dirname(os.path.abspath(args.gt)),
                                       "groundTruthViews.csv")
    truth = true_turns(views)
    errs = turn_errors(meta, truth)
    res["true_turns_deg"] = truth
    res["true_turns_from"] = views if truth is not None else "nominal"
    res["turn_errors_deg"] = errs
    res["max_turn_error_deg"] = max((abs(e) for e in errs), default=None)
    res["icp_rms_mm"] = [v.get("icp_rms_mm") for v in meta.get("views", [])]
    res["converged"] = [v.get("converged") for v in meta.get("views", [])]
    res["reported_timings_s"] = meta.get("timings_s")
    res["open3d"] = o3d.__version__
    text = json.dumps(res, indent=1)
    if args.output:
        with open(args.output, "w", encoding="utf-8") as f:
            f.write(text)
    print(text)


def cpu_model():
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def fmt(x, spec=".2f"):
    return "n/a" if x is None else format(x, spec)


def ratio(a, b):
    return "n/a" if a is None or b is None or b == 0 else f"{a / b:.2f}"


def closed(r):
    if r["watertight"]:
        return "yes"
    parts = []
    if r["boundary_edges"]:
        parts.append(f"{r['boundary_edges']} boundary edges")
    if r["non_manifold_edges"]:
        parts.append(f"{r['non_manifold_edges']} non-manifold edges")
    return "no (" + ", ".join(parts) + ")"


def topo(r):
    manifold = r["edge_manifold"] and r["non_manifold_edges"] == 0 and r["vertex_manifold"]
    oriented = r["misoriented_edges"] == 0 and r["signed_volume_l"] > 0
    return (f"{'yes' if manifold else 'no'} / "
            f"{'yes' if oriented else 'no (' + str(r['misoriented_edges']) + ' edges)'} / "
            f"{r['components']}")


def row(lead, who, r):
    """One table row: `lead` the leading cells (preset, and seed / perturbation when shown)."""
    head = "| " + " | ".join(lead) + f" | {who} |"
    if r is None:
        return head + " not yet measured | | | | | | |"
    if "error" in r:
        return head + f" {r['error']} | | | | | | |"
    turns = " ".join(f"{e:+.2f}" for e in r["turn_errors_deg"]) or "n/a"
    return (head + f" {fmt(r['chamfer_mean_mm'])} | {fmt(r['chamfer_p95_mm'])} | "
            f"{fmt(r['accuracy_mean_mm'])} / {fmt(r['completeness_mean_mm'])} | {closed(r)} | "
            f"{topo(r)} | {turns} | {fmt(r['time_s'], '.1f')} ({fmt(r.get('cpu_s'), '.1f')}) |")


PRESET_ORDER = ["M1", "F1", "M2", "F2"]


def seed_key(seed):
    try:
        return (0, int(seed), "")
    except (TypeError, ValueError):
        return (1, 0, str(seed))


def scanning_part_end(doc):
    """The heading after the doc's scanning part (its `## Scanning...` sections), where a new
    scanning section goes; None: the end of the file."""
    if not doc or not os.path.exists(doc):
        return None
    titles = [line[3:].rstrip("\n") for line in open(doc, encoding="utf-8")
              if line.startswith("## ")]
    last = max((i for i, t in enumerate(titles) if t.startswith("Scanning")), default=None)
    if last is None or last + 1 >= len(titles):
        return None
    return titles[last + 1]


def cmd_report(args):
    results = {}
    for p in sorted(glob.glob(os.path.join(args.results, "*.result.json"))):
        with open(p, encoding="utf-8") as f:
            r = json.load(f)
        preset, who = r["name"].split("/")
        if args.presets and preset not in args.presets.split():
            continue
        results.setdefault((preset, r.get("seed")), {})[who] = r
    # The seed and perturbation columns only when the results record them.
    every = [r for rs in results.values() for r in rs.values()]
    show_seed = any(r.get("seed") is not None for r in every)
    show_pert = any(r.get("perturbation") for r in every)
    lead_names = ["preset"] + (["seed"] if show_seed else []) + (
        ["perturbation"] if show_pert else [])
    lines = [
        "| " + " | ".join(lead_names) + " | pipeline | Chamfer mean (mm) | Chamfer p95 (mm) | "
        "accuracy / completeness mean (mm) | watertight | manifold / outward / components | "
        "turn errors (deg) | wall (CPU) s |",
        "|" + " --- |" * (len(lead_names) + 8),
    ]
    ratios, drifts = [], []
    for key in sorted(results, key=lambda k: (PRESET_ORDER.index(k[0]) if k[0] in PRESET_ORDER
                                              else 9, k[0], seed_key(k[1]))):
        preset, seed = key
        ours, peer = results[key].get("ours"), results[key].get("open3d")
        any_r = ours or peer
        lead = [preset] + ([str(seed) if seed is not None else "n/a"] if show_seed else []) + (
            [any_r.get("perturbation") or "none"] if show_pert else [])
        lines.append(row(lead, "ours (`avatar scan`)", ours))
        lines.append(row(lead, "Open3D peer", peer))
        still = results[key].get("still")
        if ours and still and "error" not in ours and "error" not in still:
            drifts.append((" | ".join(lead[:2] if show_seed else lead[:1]),
                           ours["chamfer_mean_mm"], still["chamfer_mean_mm"]))
        if ours and peer and "error" not in ours and "error" not in peer:
            ratios.append(
                "| " + " | ".join(lead[:2] if show_seed else lead[:1]) + " | "
                f"{ours['chamfer_mean_mm'] / peer['chamfer_mean_mm']:.2f} | "
                f"{ours['chamfer_p95_mm'] / peer['chamfer_p95_mm']:.2f} | "
                f"{ours['time_s'] / peer['time_s']:.2f} | "
                f"{ratio(ours.get('cpu_s'), peer.get('cpu_s'))} |")
    table = "\n".join(lines)
    loads = [r.get("load_before") for r in every if r.get("load_before") is not None]
    load = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "n/a"
    if ratios:
        table += ("\n\nRatios ours / Open3D (below 1 is better for us):\n\n"
                  "| preset |" + (" seed |" if show_seed else "")
                  + " Chamfer mean | Chamfer p95 | wall time | CPU time |\n"
                  "|" + " --- |" * (5 + show_seed) + "\n"
                  + "\n".join(ratios))
    else:
        table += "\n\nRatios ours / Open3D: not yet measured (`avatar scan` not available)."
    if drifts:
        worst = max(d / s for _, d, s in drifts)
        table += ("\n\nOurs against the same subject scanned with its arms held still (same seed "
                  "and perturbations, plain `avatar scan`; issue 36: within 1.5x):\n\n"
                  "| preset |" + (" seed |" if show_seed else "")
                  + " drifting arms (mm) | arms still (mm) | drifting / still |\n"
                  "|" + " --- |" * (4 + show_seed) + "\n"
                  + "\n".join(f"| {lead} | {d:.2f} | {s:.2f} | {d / s:.2f} |"
                               for lead, d, s in drifts)
                  + f"\n\nWorst drifting / still: {worst:.2f} "
                  + ("(within 1.5x)." if worst <= 1.5 else "(MISSES 1.5x)."))
    print(table)
    if not args.doc:
        return
    try:
        nproc = subprocess.run(["nproc"], capture_output=True, text=True).stdout.strip()
    except OSError:
        nproc = str(os.cpu_count())
    import open3d as o3d

    title = args.section[3:] if args.section.startswith("## ") else args.section
    seeds = args.seed.split()
    seed_text = f"seed {seeds[0]}" if len(seeds) == 1 else "seeds " + ", ".join(seeds)
    inputs = f"sensor noise on, {args.frames} frames a view, {seed_text}"
    if args.perturbation:
        inputs += f"; {args.perturbation}"
    intro = (
        f"`avatar scan` against Open3D {o3d.__version__}'s own best pipeline for this job "
        "(`pipeline/bench_scan_open3d.py`: per-view robust depth averaging, floor RANSAC, DBSCAN, "
        "global registration (FPFH features, RANSAC on the feature matches between consecutive "
        "views and from the last back to the first, each refined by multi-scale point-to-plane "
        "ICP, then the multiway pose graph optimised by Levenberg-Marquardt), TSDF integration "
        "in `t.geometry.VoxelBlockGrid`, screened Poisson with density trimming), on the same "
        f"`avatar synth scan` inputs ({inputs}).")
    if args.perturbation:
        intro += (
            " The subject turns off the mark (`avatar synth scan --turn-error SIGMA_DEG --step "
            "SIGMA_MM --arm-drift MAX_DEG`): each turn misses 90 degrees by a normal error of "
            "the turn error's sigma, each view after the first stands off view 0's spot by a "
            "normal step of the step's sigma along each horizontal axis, and each shoulder's "
            "raise and swing and each elbow's bend change by up to the arm drift.")
    # Wrapped as the doc is; a line break inside inline code renders as a space.
    intro = textwrap.fill(intro, width=96, break_long_words=False, break_on_hyphens=False)
    section = f"""## {title}

{intro}

- Machine: {cpu_model()}, {nproc} cores (`nproc`); date {datetime.date.today().isoformat()}.
- Command: `{args.command}`
- Chamfer: both surfaces sampled uniformly at 1 point per 4 mm^2, exact point-to-triangle
  distances (open3d `RaycastingScene.compute_distance`), in the view-0 camera frame (ours is
  taken there with `avatar_to_view0_camera` from `person.scan.json`); mean and 95th percentile
  of the pooled distances of both directions. Accuracy = our surface to the truth, completeness
  = the truth to our surface.
- Watertight: no boundary edge and no edge with more than two faces (counted on the triangle
  list); manifold: open3d `is_edge_manifold` and `is_vertex_manifold`; outward: the two faces
  of every edge traverse it in opposite directions and the signed volume is positive;
  components: `cluster_connected_triangles`.
- Turn errors: estimated minus true for views 1-3, the true turns about the vertical being
  those of the scan's `groundTruthViews.csv` (+90, +180, +270 degrees unless the subject turns
  off the mark).
- Time: wall clock of the whole command (reading the PNGs included), one run at a time, and
  its CPU time (user + sys). The 1-minute load average before the runs was {load}: above
  about 0.5 other work shared the two cores, and the CPU times compare better than the wall.
- Peer settings (defaults of `bench_scan_open3d.py`, tuned on M1 and F2 for the lowest Chamfer
  mean and p95): TSDF voxel 3 mm, truncation 18 mm, Poisson depth 8, trimming below the 2%
  density quantile, colour integrated. Poisson depth 9 or 10 was slower and less complete
  after trimming (more and larger holes), 4-5 mm voxels and 9-12 mm truncation less accurate,
  and a bilateral filter of the averaged depth maps made it worse. Registration: FPFH on a
  15 mm voxel (radius 75 mm), RANSAC (10,000 iterations, 0.999 confidence, edge-length and
  distance checkers) on the feature matches whose normals a turn of 60, 90 or 120 degrees
  (each +- 30) about the floor normal carries onto each other, the turn direction chosen once
  (both tried on the pairs with view 0), results tilted over 5 degrees or turned outside
  90 +- 45 rejected: plain feature matching laid a side view on the mirror image of the back
  view (a turn some 190 degrees off), which a body's views overlap better than the true fit;
  the lowest ICP residual among the hypotheses within 0.7 of the best fitness; no final
  all-against-all ICP pass (it made M1 worse after the pose graph, 1.42 against 1.34 mm).
  Fast global registration instead of RANSAC was as accurate where both worked and 15 degrees
  off on one of six perturbed scans. `--nominal` keeps the former registration (ICP from the
  nominal turns, both directions tried).

{table}
"""
    doc = args.doc
    replace_section(doc, title, section, before=scanning_part_end(doc))
    print(f"rewrote the {title} section of {doc}", file=sys.stderr)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval")
    e.add_argument("--gt", required=True)
    e.add_argument("--mesh", required=True)
    e.add_argument("--json")
    e.add_argument("--frame", choices=("avatar", "camera"), default="camera")
    e.add_argument("--time", type=float, help="wall-clock seconds of the run")
    e.add_argument("--cpu", type=float, help="CPU seconds (user + sys) of the run")
    e.add_argument("--load", type=float, help="1-minute load average before the run")
    e.add_argument("--name", default="scan/peer")
    e.add_argument("--density", type=float, default=0.25, help="samples per mm^2")
    e.add_argument("--views", help="the true turns (default: groundTruthViews.csv beside --gt)")
    e.add_argument("--seed", help="the scan's seed (recorded for the report)")
    e.add_argument("--perturbation", default="",
                   help="how the subject was perturbed (recorded for the report)")
    e.add_argument("-o", "--output")
    r = sub.add_parser("report")
    r.add_argument("--results", required=True)
    r.add_argument("--command", default="pipeline/bench-scan")
    r.add_argument("--doc")
    r.add_argument("--presets", help="only these (space-separated)")
    r.add_argument("--frames", default="30")
    r.add_argument("--seed", default="7", help="the seed, or the seeds space-separated")
    r.add_argument("--perturbation", default="",
                   help="how the subject was perturbed, for the section's text")
    r.add_argument("--section", default="## Scanning",
                   help="the doc section to rewrite (added when missing)")
    args = ap.parse_args()
    cmd_eval(args) if args.cmd == "eval" else cmd_report(args)


if __name__ == "__main__":
    main()
