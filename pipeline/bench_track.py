#!/usr/bin/env python3
"""Tables of pipeline/bench-track: reads every run's summary.json under WORK/runs/SEQ/NAME-sSEED,
averages the seeds of each NAME, and prints (and optionally writes into docs/benchmarks.md) the
tracking figures against issue 8's targets and the method's own numbers. Standard library only."""
import argparse, datetime, json, os, platform, subprocess, sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from doc_section import replace_section  # noqa: E402

METHOD = "the method's figures on its own synthetic data: hybrid 67.3 / 75.6 mm, joints only 98.9 / 98.7 mm, depth only 140.2 / 152.1 mm"


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def read_joints(path):
    """frame -> 13 (x, y, z) or None, from a joints.csv / groundTruth.csv."""
    out = {}
    with open(path) as fh:
        next(fh)
        for line in fh:
            c = line.strip().split(";")
            if len(c) < 40:
                continue
            vals = []
            for j in range(13):
                try:
                    p = tuple(float(x) for x in c[1 + 3 * j:4 + 3 * j])
                    vals.append(p if all(v == v for v in p) else None)
                except ValueError:
                    vals.append(None)
            out[int(c[0])] = vals
    return out


def jumps(run_dir, summary):
    """Frames where some joint is over 300 mm off that the frame before had within 100 mm (issue 28's
    catastrophic frame), held estimates standing in for frames the run lacks, as `avatar eval` scores them."""
    truth_path = os.path.join(summary.get("sequence", ""), "groundTruth.csv")
    run_path = os.path.join(run_dir, "joints.csv")
    if not (os.path.isfile(truth_path) and os.path.isfile(run_path)):
        return None
    truth, run = read_joints(truth_path), read_joints(run_path)
    last = [None] * 13
    prev_err = [None] * 13
    n = 0
    for fr in sorted(truth):
        est = run.get(fr, [None] * 13)
        errs = []
        for j in range(13):
            if est[j] is not None:
                last[j] = est[j]
            t, e = truth[fr][j], last[j]
            errs.append(None if t is None or e is None else sum((a - b) ** 2 for a, b in zip(t, e)) ** 0.5)
        if any(e is not None and e > 300 and p is not None and p <= 100 for e, p in zip(errs, prev_err)):
            n += 1
        prev_err = errs
    return n


def load(work):
    """Every run's summary, grouped by sequence and run name (the `-sSEED` suffix dropped)."""
    runs = {}
    root = os.path.join(work, "runs")
    for seq in sorted(os.listdir(root)):
        d = os.path.join(root, seq)
        if not os.path.isdir(d):
            continue
        for name in sorted(os.listdir(d)):
            p = os.path.join(d, name, "summary.json")
            if os.path.isfile(p):
                base, _, seed = name.rpartition("-s")
                if not (base and seed.isdigit()):
                    base = name
                summary = json.load(open(p))
                summary["jumps"] = jumps(os.path.join(d, name), summary)
                runs.setdefault(seq, {}).setdefault(base, []).append(summary)
    return runs


def f(v, digits=1):
    return "-" if v is None else f"{v:.{digits}f}"


def mean(runs, key):
    vals = [r[key] for r in runs if r.get(key) is not None]
    return sum(vals) / len(vals) if vals else None


def cell(r, n, key="delta_mm", digits=1):
    """A run group's mean with the number of runs in brackets."""
    v = mean(r.get(n, []), key)
    return "-" if v is None else f"{v:.{digits}f} ({len(r[n])})"


def personalization(out, checks, table, models, own_of, own_run, prefix):
    """The rows of a Table 6.4 (each sequence's Δ with each model, the best in bold; the
    sequence's own model is its `own_run`) and a check per row that the own model is best."""
    out.append("| sequence | " + " | ".join(f"model {m}" for m in models) + " |")
    out.append("| --- |" + " --- |" * len(models))
    for seq, r in table:
        own = own_of(seq)
        vals = {m: mean(r.get(own_run if m == own else f"model-{m}", []), "delta_mm") for m in models}
        seen = {m: v for m, v in vals.items() if v is not None}
        best = min(seen, key=seen.get) if seen else None
        cells = [("**" + f(vals[m]) + "**") if m == best else f(vals[m]) for m in models]
        out.append(f"| {seq} | " + " | ".join(cells) + " |")
        if best is not None:
            checks.append((f"{prefix}{seq}: own model {own} best (best: {best})", best == own))


def rig_error(work, person):
    """Mean and worst distance (mm) of the pipeline model's rig joints from the body's own, in
    the scan's frame: `synth scan`'s true joints (view 0's camera frame) brought back through
    the scan's `avatar_to_view0_camera`, so that where `avatar scan` puts its origin does not
    count; the body's own frame when the scan's files are missing."""
    ours = os.path.join(work, "models", person + ".joints.csv")
    truth = os.path.join(work, "unseen", person, "joints.csv")
    if not (os.path.isfile(ours) and os.path.isfile(truth)):
        return None
    rd = lambda p: {l.split(";")[0]: tuple(map(float, l.split(";")[1:4])) for l in open(p).read().split("\n")[1:] if l.strip()}
    o, t = rd(ours), rd(truth)
    cam_csv = os.path.join(work, "models", "scan-" + person, "groundTruthJoints.csv")
    scan_json = os.path.join(work, "models", person + ".scan.json")
    if os.path.isfile(cam_csv) and os.path.isfile(scan_json):
        m = json.load(open(scan_json))["avatar_to_view0_camera"]
        r = [[m[4 * i + j] for j in range(3)] for i in range(3)]
        c = [m[4 * i + 3] for i in range(3)]
        back = lambda p: tuple(sum(r[k][i] * (p[k] - c[k]) for k in range(3)) for i in range(3))
        t = {k: back(p) for k, p in rd(cam_csv).items() if k in t}
    e = [sum((x - y) ** 2 for x, y in zip(o[k], t[k])) ** 0.5 for k in t if k in o]
    return (sum(e) / len(e), max(e)) if e else None


def unseen_tables(out, checks, unseen, upersons, a):
    """The unseen bodies' table (hybrid and joints only, coverage, jumps, their rigs' error) and
    their Table 6.4, with the issue's targets as checks."""
    out.append("")
    out.append("### Unseen bodies and motions (report only)\n")
    out.append(f"MakeHuman bodies no constant was fitted on (`pipeline/makehuman-bodies`), with MakeHuman's own joints "
               f"in MPFB2's T-pose, the validation data's definitions (`makehuman_truth`, `makehuman_tpose.py`, "
               f"`makehuman_truth --repose`: the importer's skin weights on that pose's skin and joints), "
               f"filmed by `avatar synth seq` (this project's renderer, sensor and detector models, seed 11) performing the report "
               f"motions (never tracked while tuning), 150 frames each, tracked with the pipeline's model of the body (`synth scan` "
               f"-> `scan` -> `rig`, built-in template -> `decimate --faces {a.faces}`), at {a.default.replace('x', ' x ')}; Δ (mm, mean "
               f"over seeds, runs in brackets). Rig: the pipeline model's joints against the body's own in the scan's frame (mean / worst, mm).\n")
    uh = ["sequence", "hybrid Δ", "spread", "coverage", "re-inits", "jumps", "joints only", "hybrid / joints only", "rig (mm)", "fps"]
    out.append("| " + " | ".join(uh) + " |")
    out.append("|" + " --- |" * len(uh))
    hyb = f"hybrid-{a.default}"
    allh, allj = [], []
    for seq, r in sorted(unseen.items()):
        h, j = mean(r.get(hyb, []), "delta_mm"), mean(r.get("joints-only", []), "delta_mm")
        ratio = h / j if h is not None and j else None
        hs = [x["delta_mm"] for x in r.get(hyb, []) if x.get("delta_mm") is not None]
        cov = mean(r.get(hyb, []), "coverage")
        jumped = [x["jumps"] for x in r.get(hyb, []) if x.get("jumps") is not None]
        rig = rig_error(a.work, seq.split("-", 1)[0])
        out.append("| " + " | ".join([seq, cell(r, hyb), f"{min(hs):.1f}-{max(hs):.1f}" if hs else "-",
                                        f(None if cov is None else 100 * cov) + "%", f(mean(r.get(hyb, []), "initialisations")),
                                        str(sum(jumped)) if jumped else "-", cell(r, "joints-only"), f(ratio, 2),
                                        f"{rig[0]:.1f} / {rig[1]:.1f}" if rig else "-", f(mean(r.get(hyb, []), "fps"))]) + " |")
        if h is not None:
            allh.append(h)
        if j is not None:
            allj.append(j)
        if jumped:
            checks.append((f"unseen {seq}: {sum(jumped)} frames over {len(jumped)} runs with a joint 300 mm off that the frame "
                           f"before had within 100 mm (none)", sum(jumped) == 0))
    if allh:
        mh = sum(allh) / len(allh)
        checks.append((f"unseen sequences, simulated detections: hybrid Δ {mh:.1f} mm on average over {len(allh)} (<= 45)", mh <= 45.0))
        for seq, r in sorted(unseen.items()):
            h = mean(r.get(hyb, []), "delta_mm")
            if h is not None:
                checks.append((f"unseen {seq}: hybrid Δ {h:.1f} mm <= 45", h <= 45.0))
    if allh and allj and len(allh) == len(allj):
        ratio = sum(allh) / sum(allj)
        checks.append((f"unseen sequences: hybrid {100 * (1 - ratio):.0f}% below joints only on average (>= 30%)", ratio <= 0.7))
    table = [(seq, r) for seq, r in sorted(unseen.items()) if any(n.startswith("model-") for n in r)]
    if table:
        models = sorted({n[len("model-"):] for _, r in table for n in r if n.startswith("model-")} | set(upersons),
                        key=lambda m: (m not in upersons, upersons.index(m) if m in upersons else 0, m))
        out.append("")
        out.append(f"Personalization on the unseen bodies (the method's Table 6.4): Δ (mm) of each sequence tracked with its "
                   f"own pipeline model, the next unseen body's, M1's and P, at {a.default.replace('x', ' x ')}; a dash: not run; "
                   f"best of the row in bold.\n")
        personalization(out, checks, table, models, lambda seq: seq.split("-", 1)[0], hyb, "unseen ")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", required=True)
    ap.add_argument("--command", default="pipeline/bench-track")
    ap.add_argument("--load", default="?")
    ap.add_argument("--presets", default="M1,F1,M2,F2")
    ap.add_argument("--faces", default="1500")
    ap.add_argument("--small", default="64x20", help="the smaller budget (personalization)")
    ap.add_argument("--default", default="64x64", help="the default budget (accuracy targets)")
    ap.add_argument("--doc")
    ap.add_argument("--validation", default="", help="validation persons (V1,V2): their sequences get their own tables")
    ap.add_argument("--unseen", default="", help="unseen MakeHuman bodies (u1,u2,...): their sequences get their own tables")
    a = ap.parse_args()
    runs = load(a.work)
    vpersons = [v for v in a.validation.split(",") if v]
    is_validation = lambda seq: any(seq.startswith(v + "_") for v in vpersons)
    validation = {k: v for k, v in runs.items() if is_validation(k)}
    runs = {k: v for k, v in runs.items() if not is_validation(k)}
    upersons = [u for u in a.unseen.split(",") if u]
    is_unseen = lambda seq: any(seq.startswith(u + "-") for u in upersons)
    unseen = {k: v for k, v in runs.items() if is_unseen(k)}
    runs = {k: v for k, v in runs.items() if not is_unseen(k)}
    if not runs and not validation and not unseen:
        sys.exit(f"no runs under {a.work}/runs")
    presets = a.presets.split(",")
    budgets = sorted({n[len("hybrid-"):] for r in runs.values() for n in r if n.startswith("hybrid-")},
                     key=lambda b: [int(x) for x in b.split("x")])
    out = []
    out.append("## Tracking\n")
    out.append(f"`avatar track` (CPU, `src/track/`) on two kinds of data. **Own synth**: `avatar synth seq` sequences of the built-in persons "
               f"performing the CMU motions (sensor noise and the simulated detector on, seed 11), each tracked "
               f"with the model the pipeline makes of the person (`synth scan` -> `scan` -> `rig` with the next preset's body as the "
               f"template -> `decimate --faces {a.faces}`; never the true body). **Validation**: `../shared/validation`'s sequences, "
               f"made by another renderer and sensor model of MakeHuman persons, tracked with the pipeline's model of each person "
               f"(`rig` of its `mesh.ply` with the built-in template, `decimate --faces {a.faces}`), with the simulated detections and with MediaPipe BlazePose's. "
               f"64x64 tiles, linear-blend skinning. Δ is the mean joint error over the 13 evaluation joints and every ground-truth frame "
               f"(`avatar eval`: a frame the run lacks is scored with its last estimate; coverage is the share the run reported itself); "
               f"re-inits are the (re)initialisations a run made, the first frame included; jumps are frames, summed over the seeds, "
               f"where a joint is over 300 mm off that the frame before had within 100 mm; "
               f"fps is tracking time only (frames are read ahead on another thread). Every figure is the mean "
               f"over runs with different swarm seeds (`--seed`; the number of runs is in brackets), as the method averaged 5 runs: "
               f"one run of one sequence moves by up to 15 mm with the seed.\n")
    frames = sorted({s["frames"] for r in runs.values() for v in r.values() for s in v})
    out.append(f"- Machine: {cpu_name()}, {os.cpu_count()} cores (`nproc`); date {datetime.date.today()}; "
               f"load average before the runs {a.load}.")
    out.append(f"- Command: `{a.command}`; {', '.join(map(str, frames))} frames a sequence.")
    out.append(f"- For scale, {METHOD} (a GTX 970 GPU gave it 10 fps at 64 x 20).")
    out.append(f"- Joints only, depth only and canonical PSO run at the default budget {a.default.replace('x', ' x ')}, "
               f"like the hybrid they are compared with.")
    out.append("- Tuning and report data: the tracker's constants and choices (`docs/track.md`) were set on the **tuning** "
               "sequences, own synth (CMU 02_03 and 05_01 from frame 0) and the validation walk V1 (CMU 02_03); the **report** "
               "sequences set no constant (they were measured, not tuned on): the validation dance V2 (CMU 05_01 frames 0-74, another person, "
               "renderer and an unregistered sensor) and the unseen bodies' sequences (CMU 05_01 from frame 300 and the built-in "
               "jumping-jack, motions no run had tracked before).\n")
    if runs:
        out.append("### Own synth\n")
    head = ["sequence"] + [f"hybrid {b} Δ (mm)" for b in budgets] + [f"hybrid {a.default} spread (mm)", "coverage", "re-inits", "jumps", "joints only", "depth only",
                                                                      "canonical PSO", "hybrid / joints only"] + \
           [f"fps {b}" for b in budgets]
    if runs:
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + " --- |" * len(head))
    checks = []
    perturbed, canonical = [], []

    for seq, r in runs.items():
        d = lambda n: mean(r.get(n, []), "delta_mm")
        fps = lambda n: mean(r.get(n, []), "fps")
        h = d(f"hybrid-{a.default}")
        j = d("joints-only")
        ratio = h / j if h is not None and j else None
        hs = [x["delta_mm"] for x in r.get(f"hybrid-{a.default}", []) if x.get("delta_mm") is not None]
        spread = f"{min(hs):.1f}-{max(hs):.1f}" if hs else "-"
        cov = mean(r.get(f"hybrid-{a.default}", []), "coverage")
        reinit = mean(r.get(f"hybrid-{a.default}", []), "initialisations")
        jumped = [x["jumps"] for x in r.get(f"hybrid-{a.default}", []) if x.get("jumps") is not None]
        if jumped:
            checks.append((f"{seq}: {sum(jumped)} frames over {len(jumped)} runs with a joint 300 mm off that the frame before "
                           f"had within 100 mm (none)", sum(jumped) == 0))
        row = [seq] + [cell(r, f"hybrid-{b}") for b in budgets] + [spread, f(None if cov is None else 100 * cov) + "%", f(reinit),
                                                                   str(sum(jumped)) if jumped else "-", cell(r, "joints-only"), cell(r, "depth-only"),
                                                                   cell(r, "canonical"), f(ratio, 2)] + \
              [f(fps(f"hybrid-{b}")) for b in budgets]
        out.append("| " + " | ".join(row) + " |")
        if h is not None:
            checks.append((f"{seq}: hybrid Δ {h:.1f} mm at {a.default} <= 45", h <= 45.0))
        if ratio is not None:
            checks.append((f"{seq}: hybrid {100 * (1 - ratio):.0f}% below joints only (>= 30%)", ratio <= 0.7))
        if h is not None and d("canonical") is not None:
            perturbed.append(h)
            canonical.append(d("canonical"))
        for b, target in (("64x20", 10.0), ("64x64", 3.0)):
            v = fps(f"hybrid-{b}")
            if v is not None:
                checks.append((f"{seq}: {v:.1f} fps at {b} (>= {target:g})", v >= target))
        # The full body at the default budget (runs before 2026-12-13 used the smaller one).
        for full_name, budget in ((f"full-model-{a.default}", a.default), ("full-model", a.small)):
            full, dec = d(full_name), d(f"hybrid-{budget}")
            if full is not None and dec is not None:
                checks.append((f"{seq}: decimated model {dec:.1f} mm vs full {full:.1f} mm at {budget} "
                               f"({len(r[full_name])} seeds; within 3 mm)", abs(dec - full) <= 3.0))
                break
    if perturbed:
        mp, mc = sum(perturbed) / len(perturbed), sum(canonical) / len(canonical)
        checks.append((f"perturbed PSO {mp:.1f} mm vs canonical {mc:.1f} mm on average over {len(perturbed)} sequences "
                       f"(no worse)", mp <= mc))
    # Personalization table (the method's Table 6.4).
    models = presets + ["P"]
    table = [(seq, r) for seq, r in runs.items() if any(n.startswith("model-") for n in r)]
    if table:
        out.append("")
        out.append(f"Personalization (the method's Table 6.4): Δ (mm) of each sequence tracked with each person's model "
                   f"at {a.small.replace('x', ' x ')} (mean over seeds); the sequence's own model is `hybrid-{a.small}`; "
                   f"P is the primitives model sized like M1 (M1's true skeleton), on M1's sequences sized like M2; "
                   f"best of the row in bold.\n")
        personalization(out, checks, table, models, lambda seq: seq.split("-", 1)[0], f"hybrid-{a.small}", "")
    # Validation: data this project did not make.
    if validation:
        out.append("")
        out.append("### Validation (independent data)\n")
        out.append(f"At {a.default.replace('x', ' x ')}; Δ (mm, mean over seeds, runs in brackets); the spread is over the seeds.\n")
        vh = ["sequence", "hybrid Δ", "spread", "coverage", "re-inits", "jumps", "joints only", "hybrid / joints only",
              "MediaPipe: hybrid Δ", "spread", "re-inits", "jumps", "joints only", "hybrid / joints only", "fps", "150 frames (s)"]
        out.append("| " + " | ".join(vh) + " |")
        out.append("|" + " --- |" * len(vh))
        for seq, r in validation.items():
            d = lambda n: mean(r.get(n, []), "delta_mm")
            row = [seq]
            for hyb, jo, label in ((f"hybrid-{a.default}", "joints-only", "simulated detections"),
                                   ("mediapipe", "joints-only-mediapipe", "MediaPipe detections")):
                h, j = d(hyb), d(jo)
                ratio = h / j if h is not None and j else None
                hs = [x["delta_mm"] for x in r.get(hyb, []) if x.get("delta_mm") is not None]
                row += [cell(r, hyb), f"{min(hs):.1f}-{max(hs):.1f}" if hs else "-"]
                if hyb != "mediapipe":
                    cov = mean(r.get(hyb, []), "coverage")
                    row.append(f(None if cov is None else 100 * cov) + "%")
                jumped = [x["jumps"] for x in r.get(hyb, []) if x.get("jumps") is not None]
                row += [f(mean(r.get(hyb, []), "initialisations")), str(sum(jumped)) if jumped else "-", cell(r, jo), f(ratio, 2)]
                if jumped:
                    checks.append((f"validation {seq}, {label}: {sum(jumped)} frames over {len(jumped)} runs with a joint 300 mm off "
                                   f"that the frame before had within 100 mm (none)", sum(jumped) == 0))
                target = 45.0 if hyb != "mediapipe" else 40.0
                if h is not None:
                    checks.append((f"validation {seq}, {label}: hybrid Δ {h:.1f} mm <= {target:g}", h <= target))
                if ratio is not None:
                    checks.append((f"validation {seq}, {label}: hybrid {100 * (1 - ratio):.0f}% below joints only (>= 30%)", ratio <= 0.7))
            fps = mean(r.get(f"hybrid-{a.default}", []), "fps")
            row += [f(fps), f(None if not fps else 150.0 / fps)]
            out.append("| " + " | ".join(row) + " |")
            if fps:
                checks.append((f"validation {seq}: 150 frames in {150.0 / fps:.0f} s at {a.default} with {a.faces} triangles (<= 50 s)",
                               150.0 / fps <= 50.0))
        vmodels = vpersons + ["M1", "P"]
        vtable = [(seq, r) for seq, r in validation.items() if any(n.startswith("model-") for n in r)]
        if vtable:
            out.append("")
            out.append(f"Personalization on the validation data (the method's Table 6.4): Δ (mm) of each validation sequence "
                       f"tracked with each validation person's pipeline model, M1's pipeline model and the primitives model P, "
                       f"at {a.default.replace('x', ' x ')}, simulated detections; best of the row in bold.\n")
            personalization(out, checks, vtable, vmodels, lambda seq: seq.split("_", 1)[0], f"hybrid-{a.default}",
                            "validation ")
    if unseen:
        unseen_tables(out, checks, unseen, upersons, a)
    out.append("")
    out.append("Targets (issues 8 and 28):\n")
    for text, ok in checks:
        out.append(f"- {'holds' if ok else 'MISSES'}: {text}")
    text = "\n".join(out) + "\n"
    print(text)
    if a.doc:
        replace_section(a.doc, "Tracking", text, before="Rendering")
        print(f"rewrote the Tracking section of {a.doc}", file=sys.stderr)


if __name__ == "__main__":
    main()
