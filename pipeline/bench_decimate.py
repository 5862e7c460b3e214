#!/usr/bin/env python3
"""Runs and reports pipeline/bench-decimate: `avatar decimate` against MeshLab's quadric edge
collapse (PyPI pymeshlab) and fast-simplification (PyPI), same inputs, same face counts.

  bench_decimate.py peers --input IN.ply --name NAME --targets 20000,2000,1200 --reps 3 --out DIR
      Runs pymeshlab's meshing_decimation_quadric_edge_collapse (its default quality settings,
      preservetopology=True, targetfacenum=N) and fast_simplification.simplify(target_count=N)
      on IN.ply; times the simplification call alone (best of --reps, wall and CPU) and the
      whole load-simplify-save in this process; writes DIR/NAME-{pml,fs}-N.ply and
      DIR/NAME-peers.json.

  bench_decimate.py ours --avatar BIN --input IN.ply [--tri IN.tri] --name NAME --targets ...
      Runs `avatar decimate IN.ply -o DIR/NAME-ours-N.ply --faces N` --reps times per target:
      the simplification time is the one the command prints (best of --reps), the end-to-end
      time the process's wall clock (best of --reps), CPU its user + sys. With --tri, also
      writes the rigged DIR/NAME-ours-N.tri from IN.tri for the skinning figures.

  bench_decimate.py matched --avatar BIN --input IN.ply --name NAME --reps 5 --out DIR
      Where a peer's output in DIR/NAME-peers.json missed its target by more than 1% (fast-
      simplification cannot always get down to it), runs ours at the peer's actual count too
      (DIR/NAME-ours-at-N.ply, DIR/NAME-ours-matched.json), so that the report compares errors
      and times at the same face count.

  bench_decimate.py measure-list --work DIR
      Prints the `input output` pairs of every run in DIR (ours, ours at matched counts, peers)
      for `bench_measure`.

  bench_decimate.py report --work DIR --command CMD [--doc docs/benchmarks.md]
      Joins DIR/*-peers.json, DIR/*-ours.json, DIR/measure.json (the Hausdorff distances that
      `cargo test --test decimate bench_measure` computed) and DIR/skinning.json, prints the
      tables and the targets of issue 7, and rewrites the `## Decimation` section of the doc
      (the rest of the file is left as it is).
"""

import argparse
import datetime
import glob
import json
import os
import platform
import re
import resource
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from doc_section import replace_section  # noqa: E402


def targets_arg(text):
    return [int(t) for t in text.split(",") if t.strip()]


# --- peers ----------------------------------------------------------------------------------


def load_arrays(path):
    """The mesh at `path` as the contiguous vertex (float64) and face (int64) arrays that
    fast-simplification takes, read by pymeshlab."""
    import numpy as np
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(path)
    v = np.ascontiguousarray(ms.current_mesh().vertex_matrix(), dtype=np.float64)
    f = np.ascontiguousarray(ms.current_mesh().face_matrix(), dtype=np.int64)
    return v, f


def run_peers(args):
    import fast_simplification
    import pymeshlab

    result = {"name": args.name, "input": args.input, "runs": []}
    vertices, faces = load_arrays(args.input)
    result["input_triangles"] = int(len(faces))
    for n in args.targets:
        # MeshLab: a fresh copy of the input for every repetition, only the filter timed.
        best, best_cpu, out_faces = float("inf"), float("inf"), 0
        for rep in range(args.reps):
            ms = pymeshlab.MeshSet()
            t0 = time.perf_counter()
            ms.load_new_mesh(args.input)
            t1, c1 = time.perf_counter(), time.process_time()
            ms.meshing_decimation_quadric_edge_collapse(targetfacenum=n, preservetopology=True)
            t2, c2 = time.perf_counter(), time.process_time()
            path = os.path.join(args.out, f"{args.name}-pml-{n}.ply")
            if rep == 0:
                ms.save_current_mesh(path)
                end_to_end = time.perf_counter() - t0
            best, best_cpu = min(best, t2 - t1), min(best_cpu, c2 - c1)
            out_faces = ms.current_mesh().face_number()
        result["runs"].append(
            {"tool": "pml", "target": n, "triangles": int(out_faces), "simplify_s": best,
             "simplify_cpu_s": best_cpu, "end_to_end_s": end_to_end,
             "output": os.path.join(args.out, f"{args.name}-pml-{n}.ply")}
        )
        print(f"{args.name} pymeshlab {n}: {out_faces} triangles, {best:.3f} s", file=sys.stderr)

        best, best_cpu = float("inf"), float("inf")
        for rep in range(args.reps):
            t0 = time.perf_counter()
            if rep == 0:
                v, f = load_arrays(args.input)
            else:
                v, f = vertices, faces
            t1, c1 = time.perf_counter(), time.process_time()
            points, tris = fast_simplification.simplify(v, f, target_count=n)
            t2, c2 = time.perf_counter(), time.process_time()
            if rep == 0:
                out = pymeshlab.MeshSet()
                out.add_mesh(pymeshlab.Mesh(points, tris))
                out.save_current_mesh(os.path.join(args.out, f"{args.name}-fs-{n}.ply"))
                end_to_end = time.perf_counter() - t0
            best, best_cpu = min(best, t2 - t1), min(best_cpu, c2 - c1)
        result["runs"].append(
            {"tool": "fs", "target": n, "triangles": int(len(tris)), "simplify_s": best,
             "simplify_cpu_s": best_cpu, "end_to_end_s": end_to_end,
             "output": os.path.join(args.out, f"{args.name}-fs-{n}.ply")}
        )
        print(f"{args.name} fast-simplification {n}: {len(tris)} triangles, {best:.3f} s",
              file=sys.stderr)
    result["versions"] = {
        "pymeshlab": version_of("pymeshlab"),
        "fast-simplification": version_of("fast-simplification"),
        "numpy": version_of("numpy"),
    }
    with open(os.path.join(args.out, f"{args.name}-peers.json"), "w") as fh:
        json.dump(result, fh, indent=1)


def version_of(package):
    try:
        from importlib.metadata import version

        return version(package)
    except Exception:  # noqa: BLE001 - a missing version is not worth failing over
        return "?"


# --- ours -----------------------------------------------------------------------------------

SIMPLIFY_RE = re.compile(r"decimated (\d+) -> (\d+) triangles in ([0-9.]+) s")


def run_avatar(argv):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    m = SIMPLIFY_RE.search(done.stdout)
    if not m:
        raise SystemExit(f"no timing in the output of {' '.join(argv)}:\n{done.stdout}")
    return int(m.group(2)), float(m.group(3)), wall, cpu, done.stdout


def fast_caller(path):
    """A function that times one fast-simplification call on the input at `path` to a target
    (s); the input is read once, here."""
    import fast_simplification

    v, f = load_arrays(path)

    def call(target):
        t0 = time.perf_counter()
        fast_simplification.simplify(v, f, target_count=target)
        return time.perf_counter() - t0

    return call


def best_of_ours(args, out, n, fast=None, fast_target=None):
    """`avatar decimate` of args.input to n triangles, args.reps times: the triangle count, the
    best simplify, end-to-end and process CPU times (s), and, with `fast`, the best of as many
    fast-simplification calls to `fast_target` made one after each of ours (None without)."""
    best, best_wall, best_cpu, tris = float("inf"), float("inf"), float("inf"), 0
    best_fast = None
    for _ in range(args.reps):
        tris, simplify_s, wall, cpu, _ = run_avatar(
            [args.avatar, "decimate", args.input, "-o", out, "--faces", str(n)]
        )
        best, best_wall, best_cpu = min(best, simplify_s), min(best_wall, wall), min(best_cpu, cpu)
        if fast is not None:
            t = fast(fast_target or n)
            best_fast = t if best_fast is None else min(best_fast, t)
    return tris, best, best_wall, best_cpu, best_fast


def run_ours(args):
    result = {"name": args.name, "input": args.input, "runs": []}
    fast = fast_caller(args.input)
    for n in args.targets:
        out = os.path.join(args.out, f"{args.name}-ours-{n}.ply")
        tris, best, best_wall, best_cpu, fs = best_of_ours(args, out, n, fast)
        run = {"tool": "ours", "target": n, "triangles": tris, "simplify_s": best,
               "end_to_end_s": best_wall, "process_cpu_s": best_cpu, "output": out,
               "fs_interleaved_s": fs}
        if args.tri:
            rigged = os.path.join(args.out, f"{args.name}-ours-{n}.tri")
            _, simplify_s, _, _, _ = run_avatar(
                [args.avatar, "decimate", args.tri, "-o", rigged, "--faces", str(n)]
            )
            run["rigged"] = rigged
            run["rigged_simplify_s"] = simplify_s
        result["runs"].append(run)
        print(f"{args.name} ours {n}: {tris} triangles, {best:.3f} s ({best_wall:.3f} s in all)",
              file=sys.stderr)
    with open(os.path.join(args.out, f"{args.name}-ours.json"), "w") as fh:
        json.dump(result, fh, indent=1)


# --- matched counts ---------------------------------------------------------------------------

# A peer's count that differs from its target by more than this fraction gets ours run at it too.
MATCH_TOLERANCE = 0.01


def off_target(run):
    return abs(run["triangles"] - run["target"]) > MATCH_TOLERANCE * run["target"]


def run_matched(args):
    with open(os.path.join(args.out, f"{args.name}-peers.json")) as fh:
        peers = json.load(fh)
    counts = sorted({r["triangles"] for r in peers["runs"] if off_target(r) and r["triangles"] > 0},
                    reverse=True)
    result = {"name": args.name, "input": args.input, "runs": []}
    fast = fast_caller(args.input)
    for n in counts:
        out = os.path.join(args.out, f"{args.name}-ours-at-{n}.ply")
        # fast-simplification interleaved at the target that made it reach n.
        target = next((r["target"] for r in peers["runs"]
                       if r["tool"] == "fs" and r["triangles"] == n), None)
        tris, best, best_wall, best_cpu, fs = best_of_ours(
            args, out, n, fast if target else None, target)
        result["runs"].append({"tool": "ours@", "target": n, "triangles": tris, "simplify_s": best,
                               "end_to_end_s": best_wall, "process_cpu_s": best_cpu,
                               "output": out, "fs_interleaved_s": fs})
        print(f"{args.name} ours at a peer's count {n}: {tris} triangles, {best:.3f} s",
              file=sys.stderr)
    with open(os.path.join(args.out, f"{args.name}-ours-matched.json"), "w") as fh:
        json.dump(result, fh, indent=1)


def result_files(work):
    return (sorted(glob.glob(os.path.join(work, "*-ours.json")))
            + sorted(glob.glob(os.path.join(work, "*-ours-matched.json")))
            + sorted(glob.glob(os.path.join(work, "*-peers.json"))))


def run_measure_list(args):
    for path in result_files(args.work):
        with open(path) as fh:
            data = json.load(fh)
        for run in data["runs"]:
            print(f"{data['input']} {run['output']}")


# --- report ---------------------------------------------------------------------------------

INPUT_LABELS = {
    "body200k": "built-in M1, 200k triangles (4 mm grid)",
    "mh107k": "MakeHuman female, Loop-subdivided once (107k)",
    "scan": "`avatar scan` of M1 (synth scan, sensor noise on)",
}


def cpu_model():
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def fmt(x, digits=3):
    return "-" if x is None else f"{x:.{digits}f}"


def gather(work):
    measures = {}
    path = os.path.join(work, "measure.json")
    if os.path.exists(path):
        with open(path) as fh:
            for m in json.load(fh):
                measures[os.path.abspath(m["candidate"])] = m
    skinning = {}
    path = os.path.join(work, "skinning.json")
    if os.path.exists(path):
        with open(path) as fh:
            for s in json.load(fh):
                skinning[os.path.abspath(s["decimated"])] = s
    inputs = {}
    for path in result_files(work):
        with open(path) as fh:
            data = json.load(fh)
        entry = inputs.setdefault(data["name"], {"runs": {}, "versions": {}})
        entry["input"] = data["input"]
        if "input_triangles" in data:
            entry["input_triangles"] = data["input_triangles"]
        entry["versions"].update(data.get("versions", {}))
        for run in data["runs"]:
            m = measures.get(os.path.abspath(run["output"]), {})
            run["mean_mm"], run["max_mm"] = m.get("mean_mm"), m.get("max_mm")
            run["watertight"] = m.get("watertight_manifold")
            if "rigged" in run:
                run["skinning"] = skinning.get(os.path.abspath(run["rigged"]))
            entry["runs"][(run["target"], run["tool"])] = run
    return inputs


def ratio(a, b):
    return None if a is None or b is None or b == 0 else a / b


def build_report(inputs, command, load):
    tool_names = {"ours": "ours (`avatar decimate`)", "pml": "MeshLab (pymeshlab)",
                  "fs": "fast-simplification"}
    lines = []
    lines.append("| input | target | simplifier | triangles | mean (mm) | max (mm) | watertight "
                 "| simplify (s) | end to end (s) |")
    lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    ratio_lines = ["| input | target | mean ours/MeshLab | max ours/MeshLab | mean ours/fast "
                   "| max ours/fast | time ours/MeshLab | time ours/fast |",
                   "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    short_names = {"pml": "MeshLab", "fs": "fast"}
    checks = []
    skin_lines = []
    matched_notes = []
    for name, entry in inputs.items():
        label = INPUT_LABELS.get(name, name)
        runs = entry["runs"]
        targets = sorted({t for t, tool in runs if tool != "ours@"}, reverse=True)
        for n in targets:
            row = lambda who, r: lines.append(  # noqa: E731 - one table row
                f"| {label} | {n} | {who} | {r['triangles']} | "
                f"{fmt(r['mean_mm'])} | {fmt(r['max_mm'], 2)} | "
                f"{ {True: 'yes', False: 'no', None: '-'}[r.get('watertight')]} | "
                f"{fmt(r['simplify_s'])} | {fmt(r['end_to_end_s'])} |"
            )
            for tool in ("ours", "pml", "fs"):
                if runs.get((n, tool)):
                    row(tool_names[tool], runs[(n, tool)])
            o, p, f = runs.get((n, "ours")), runs.get((n, "pml")), runs.get((n, "fs"))
            if not (o and p and f):
                continue
            # Against a peer that missed the target, ours at the peer's count.
            against = {}
            for tool, peer in (("pml", p), ("fs", f)):
                against[tool] = o
                if off_target(peer):
                    m = runs.get((peer["triangles"], "ours@")) or runs.get((peer["triangles"], "ours"))
                    if m:
                        against[tool] = m
                        row(f"ours at {peer['triangles']} (the count {tool_names[tool]} reached)", m)
                        matched_notes.append((label, n, tool_names[tool], peer["triangles"]))
            op, of = against["pml"], against["fs"]
            rs = [ratio(op["mean_mm"], p["mean_mm"]), ratio(op["max_mm"], p["max_mm"]),
                  ratio(of["mean_mm"], f["mean_mm"]), ratio(of["max_mm"], f["max_mm"]),
                  ratio(op["simplify_s"], p["simplify_s"]),
                  # Against fast-simplification's calls interleaved with these (same machine
                  # state), where they were made.
                  ratio(of["simplify_s"], of.get("fs_interleaved_s") or f["simplify_s"])]
            shown = str(n)
            for tool, peer in (("pml", p), ("fs", f)):
                if against[tool] is not o:
                    shown += f" ({short_names[tool]} at {peer['triangles']})"
            ratio_lines.append(f"| {label} | {shown} | " + " | ".join(fmt(x, 2) for x in rs) + " |")
            miss = []
            if rs[0] is not None and rs[0] > 1.05:
                miss.append(f"mean {100 * (rs[0] - 1):+.0f}% against MeshLab")
            if rs[1] is not None and rs[1] > 1.05:
                miss.append(f"max {100 * (rs[1] - 1):+.0f}% against MeshLab")
            if rs[2] is not None and rs[2] >= 1.0:
                miss.append("mean not below fast-simplification's")
            if rs[3] is not None and rs[3] >= 1.0:
                miss.append("max not below fast-simplification's")
            if rs[4] is not None and rs[4] >= 1.0:
                miss.append("slower than MeshLab")
            if rs[5] is not None and rs[5] >= 1.0:
                miss.append("slower than fast-simplification")
            if against["fs"] is not o:
                miss = [m + (f" (at its {f['triangles']})" if "fast-simplification" in m else "")
                        for m in miss]
            checks.append((label, n, miss))
            s = o.get("skinning")
            if s:
                if s.get("peer_posed_mean_mm") is not None:
                    peer = (f"{fmt(s['peer_rest_mean_mm'])} / {fmt(s['peer_posed_mean_mm'])} "
                            f"({fmt(s['peer_worst_posed_mean_mm'])}) | "
                            f"{s['posed_mean_mm'] / s['peer_posed_mean_mm']:.2f}")
                else:
                    peer = "- | -"
                skin_lines.append(
                    f"| {label} | {n} | {fmt(s['rest_mean_mm'])} | {fmt(s['posed_mean_mm'])} "
                    f"({fmt(s['worst_posed_mean_mm'])}) | "
                    f"{s['posed_mean_mm'] / s['rest_mean_mm']:.2f} | "
                    f"{fmt(s['worst_posed_max_mm'], 1)} | "
                    f"{fmt(s['worst_vertex_mm'], 1)} | {fmt(s['direct_mean_mm'])} | {peer} | "
                    f"{s['weights_max_sum_error']:.1e} |"
                )
    speed = []
    for name, entry in inputs.items():
        o = entry["runs"].get((2000, "ours"))
        if o and name == "body200k":
            ok = o["simplify_s"] <= 0.3
            speed.append(f"200k -> 2k in {o['simplify_s']:.3f} s: "
                         f"{'holds' if ok else 'misses'} the 0.3 s target")
    return lines, ratio_lines, checks, skin_lines, speed, matched_notes


def run_report(args):
    inputs = gather(args.work)
    if not inputs:
        raise SystemExit(f"no results in {args.work}")
    lines, ratio_lines, checks, skin_lines, speed, matched_notes = build_report(
        inputs, args.command, args.load)
    versions = {}
    for entry in inputs.values():
        versions.update(entry["versions"])
    nproc = os.cpu_count()
    date = datetime.date.today().isoformat()
    out = ["## Decimation", ""]
    out.append(
        "`avatar decimate` (quadric edge collapse, `src/decimate/`) against MeshLab's quadric edge "
        f"collapse (pymeshlab {versions.get('pymeshlab', '?')}: "
        "`meshing_decimation_quadric_edge_collapse` with its default quality settings, "
        "`preservetopology=True`, `targetfacenum=N`) and fast-simplification "
        f"{versions.get('fast-simplification', '?')} (`simplify(points, faces, target_count=N)`), "
        "on the same inputs at the same face counts (where a peer could not reach the target, "
        "ours also at the count it reached)."
    )
    out.append("")
    out.append(f"- Machine: {cpu_model()}, {nproc} cores (`nproc`); date {date}; the 1-minute "
               f"load average before the runs was {args.load} (other work shared the cores "
               "when it was above about 0.5).")
    out.append(f"- Command: `{args.command}`")
    out.append(
        "- Error: symmetric Hausdorff distance to the input, measured the same way for all three "
        "(`cargo test --release --test decimate bench_measure -- --ignored`): each surface "
        "sampled uniformly (about 500k points on the input's area, the same spacing on both) "
        "plus its vertices, exact point-to-triangle distances to the other "
        "(`mesh::closest::TriangleIndex`); mean = the average of the two one-way means over "
        "the area samples, max = the largest distance either way."
    )
    out.append(
        "- Time: the simplification call alone, best of the repetitions: ours as `avatar "
        "decimate` reports it (from the loaded model to the simplified one, attributes and rig "
        "included, on both cores), MeshLab's filter call and fast-simplification's `simplify` "
        "(both single-threaded) timed in Python around the call. The time ratios against "
        "fast-simplification use its calls made one after each of ours (as many, best of them, "
        "to the same target), since this machine's speed drifts over minutes; the table above "
        "has its own run's. End to end: ours the whole "
        "process (reading the binary PLY, simplifying, writing the PLY); theirs loading, "
        "simplifying and saving in the Python process (interpreter start not counted)."
    )
    out.append(
        "- Inputs: " + "; ".join(
            f"{INPUT_LABELS.get(n, n)}: {e.get('input_triangles', '?')} triangles"
            for n, e in inputs.items()
        ) + "."
    )
    out.append("")
    out.extend(lines)
    out.append("")
    out.append("Ratios (below 1 is better for us; time is the simplification call):")
    out.append("")
    out.extend(ratio_lines)
    out.append("")
    if matched_notes:
        out.append(
            f"Where a peer's output missed the target by more than {100 * MATCH_TOLERANCE:.0f}% "
            "(it cannot always get down to it), ours was also run at the count the peer reached "
            "(the \"ours at N\" rows), and that peer's error and time ratios and checks compare "
            "the two at that count (\"fast at N\" in the target column): "
            + "; ".join(f"{label} at {n}: {who} reached {count}"
                        for label, n, who, count in matched_notes) + "."
        )
        out.append("")
    out.append("Targets of issue 7 (error no worse than MeshLab's by more than 5%, better than "
               "fast-simplification's; faster than both; 200k -> 2k in at most 0.3 s on 2 cores):")
    out.append("")
    for s in speed:
        out.append(f"- {s}")
    for label, n, miss in checks:
        out.append(f"- {label}, {n}: " + ("all hold" if not miss else "misses: " + "; ".join(miss)))
    if skin_lines:
        out.append("")
        out.append(
            "Skinning (`bench_skinning`): the rigged decimation (from the `.tri` input; its "
            "collapses also weigh 8 sample poses of another seed, `avatar decimate --poses`) and "
            "the full model posed with the same 20 seeded poses (every angle uniform within its "
            "Table 5.1 limits, dual-quaternion skinning), symmetric Hausdorff distance between "
            "the posed surfaces (mean over the poses, worst pose in brackets), posed over rest "
            "mean, the largest distance of a posed decimated vertex to the posed full surface, "
            "for scale the mean distance of each posed full mesh to its own decimation to the "
            "same count, and the peer: MeshLab's output at the same count (from the PLY, which "
            "has no weights) with each vertex's weights read off the full model's surface at its "
            "closest point, posed the same way (rest / posed mean, worst pose), and our posed "
            "mean over its:"
        )
        out.append("")
        out.append("| input | target | rest mean (mm) | posed mean (worst) (mm) | posed / rest "
                   "| posed max (mm) | vertex max (mm) | posed, decimated directly (mm) "
                   "| MeshLab + closest-point weights: rest / posed (worst) (mm) "
                   "| posed ours / MeshLab | weight sum error |")
        out.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        out.extend(skin_lines)
    out.append("")
    out.append("For its skinning rows the scanner's output is rigged first (`avatar rig scan.ply "
               "-o scan.tri`, built-in template); they are missing where `SCAN=0` or the scan or "
               "the rig failed.")
    section = "\n".join(out) + "\n"
    print(section)
    if args.doc:
        write_section(args.doc, section)


def write_section(doc, section):
    replace_section(doc, "Decimation", section)
    print(f"rewrote the Decimation section of {doc}", file=sys.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("peers")
    p.add_argument("--input", required=True)
    p.add_argument("--name", required=True)
    p.add_argument("--targets", type=targets_arg, required=True)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--out", required=True)
    o = sub.add_parser("ours")
    o.add_argument("--avatar", required=True)
    o.add_argument("--input", required=True)
    o.add_argument("--tri")
    o.add_argument("--name", required=True)
    o.add_argument("--targets", type=targets_arg, required=True)
    o.add_argument("--reps", type=int, default=5)
    o.add_argument("--out", required=True)
    m = sub.add_parser("matched")
    m.add_argument("--avatar", required=True)
    m.add_argument("--input", required=True)
    m.add_argument("--name", required=True)
    m.add_argument("--reps", type=int, default=5)
    m.add_argument("--out", required=True)
    ml = sub.add_parser("measure-list")
    ml.add_argument("--work", required=True)
    r = sub.add_parser("report")
    r.add_argument("--work", required=True)
    r.add_argument("--command", default="pipeline/bench-decimate")
    r.add_argument("--load", default="?")
    r.add_argument("--doc")
    args = ap.parse_args()
    {"peers": run_peers, "ours": run_ours, "matched": run_matched,
     "measure-list": run_measure_list, "report": run_report}[args.what](args)


if __name__ == "__main__":
    main()
