"""Per-scan latency of a docking loop: scan in, dock command out, in a warm process (issue #10 item 4).

Every fit is the loop's: the raw simulated scan is preprocessed (``bayesdock.preprocess.preprocess``,
lattice-aware for the patch family, as ``sim.closed_loop`` does), fitted by
``bayesdock.pipeline.fit_scan`` (EM's model search, RJMCMC with the pipeline's default chains and
sweeps, the re-runs after clustering errors, then classify, objects and dock) and the plan's goal
turned into the loop's staged command (``bayesdock.motion.approach``).  Each stage's wall time comes
from the result's ``diagnostics.timings``; *interpret* is the rest of the fit (the classifier, the
objects, the dock planner, the command, and the sensor set-up of the patch family).  Kernels are
compiled first (one fit of every case, not counted).

Scans are the box-wall scene, its layout jittered by the repetition's seed, seen by the default
16-line sensor at azimuth steps chosen for about 1k, 2k and 15k returns (``SIZES``; the actual counts
after preprocessing are printed).

The docking loop (``--loops``): the first scan from the start pose is fitted without ``previous``,
its command executed with ``sim.closed_loop.execute``'s default odometry noise, the second scan
taken from the pose reached and fitted twice: with ``previous=`` (the first result's components
carried into the new frame by ``sim.closed_loop.move_components``) and ``prefer_goal`` (the goal
carried the same way), as ``sim.closed_loop`` does, and without either.  Reported: second-with-
previous / first, and second-with-previous / second-without (the same scan: the fair comparison),
the K each tried, and each plan's goal error against the simulator's truth.  ``--closed-loop N``
runs ``sim.closed_loop.run_closed_loop`` on N seeds with and without ``use_previous`` and counts
the docks.

    python benchmarks/latency.py                    # the full grid (about an hour on the shared 2-core machine)
    python benchmarks/latency.py --quick            # CI-sized: EM, patch, 1k points, one loop
    python benchmarks/latency.py --methods em --families patch,gaussian --sizes 1k,2k --reps 5

Writes reports/latency.json.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bayesdock.io import Scan  # noqa: E402
from bayesdock.motion import approach  # noqa: E402
from bayesdock.pipeline import fit_scan  # noqa: E402
from bayesdock.preprocess import preprocess  # noqa: E402
from bayesdock.result import write_json  # noqa: E402
from sim.closed_loop import dock_faces, execute, move_components, move_goal, run_closed_loop  # noqa: E402
from sim.layouts import make_scene  # noqa: E402
from sim.lidar import LidarConfig  # noqa: E402
from sim.lidar import scan as lidar_scan  # noqa: E402
from sim.scene import goal_pose, wrap_angle  # noqa: E402

#: scan size -> the sensor that gives about that many returns of the box-wall scene after preprocessing
SIZES = {"1k": LidarConfig(hres_deg=0.7), "2k": LidarConfig(hres_deg=0.35),
         "15k": LidarConfig(channels=32, hres_deg=0.1)}
START = (0.0, 0.0, math.pi / 2)
STAGES = ("preprocess", "em", "rjmcmc", "feedback", "interpret")
STANDOFF = 0.5


def simulated_scan(size: str, seed: int, pose=START):
    """The jittered box-wall scene of ``seed`` scanned from ``pose`` by the sensor of ``size``."""
    world = make_scene("box-wall", seed)
    return lidar_scan(world, pose=pose, config=SIZES[size], rng=np.random.default_rng([seed, 7]), standoff=STANDOFF)


def timed_fit(points, *, method: str, family: str, seed: int, previous=None, prefer_goal=None, sweeps=None):
    """One scan in, one command out: ``(result, stage seconds, points fitted, command or None)``."""
    t0 = time.perf_counter()
    pre = preprocess(Scan(points=points, source="latency"), lattice_aware=family == "patch")
    t1 = time.perf_counter()
    res = fit_scan(pre.points, method=method, family=family, seed=seed, standoff=STANDOFF, previous=previous,
                   prefer_goal=prefer_goal, preprocess_info=pre.diagnostics, sweeps=sweeps)
    d = res["dock"]
    cmd = approach(d["goal"])["command"] if d["found"] else None
    t2 = time.perf_counter()
    tm = res["diagnostics"].get("timings", {})
    st = {"preprocess": t1 - t0, "em": tm.get("em_seconds", 0.0), "rjmcmc": tm.get("rjmcmc_seconds", 0.0),
          "feedback": tm.get("feedback_seconds", 0.0)}
    st["interpret"] = max(0.0, (t2 - t1) - st["em"] - st["rjmcmc"] - st["feedback"])
    st["total"] = t2 - t0
    return res, st, int(pre.points.shape[0]), cmd


def _convergence(res) -> dict:
    d = res["diagnostics"]
    keys = ("rhat_k", "ess_k", "rhat_log_lik", "ess_log_lik", "k_chains_agree", "chains", "sweeps", "burn")
    return {k: d.get(k) for k in keys}


def _k_tried(res) -> list[int]:
    return sorted(int(k) for k in res["diagnostics"].get("em", {}).get("scores", {}))


def _summary(values) -> dict:
    return {"median": statistics.median(values), "min": min(values), "n": len(values)}


def run_case(size: str, method: str, family: str, seeds) -> dict:
    """Every stage's time on the scans of ``seeds``: the median and min of each, each stage's share of the medians."""
    runs = []
    for s in seeds:
        res, st, n, _ = timed_fit(simulated_scan(size, s).points, method=method, family=family, seed=s)
        run = {"seed": s, "points": n, "seconds": st, "k": res["k"]["map"], "dock_found": bool(res["dock"]["found"]),
               "k_tried": _k_tried(res)}
        if method == "rjmcmc":
            run["convergence"] = _convergence(res)
        runs.append(run)
    stages = {k: _summary([r["seconds"][k] for r in runs]) for k in (*STAGES, "total")}
    tot = sum(stages[k]["median"] for k in STAGES)
    share = {k: stages[k]["median"] / tot if tot > 0 else 0.0 for k in STAGES}
    return {"size": size, "method": method, "family": family, "points": [r["points"] for r in runs],
            "stages": stages, "share": share, "runs": runs}


def _goal_error(goal, sc) -> dict | None:
    """A plan's goal (robot frame of scan ``sc``) against the nearest true goal of a box face seen in it."""
    true = [goal_pose(f, STANDOFF) for o in sc.truth if o["kind"] == "box" for f in dock_faces(o)]
    if goal is None or not true:
        return None
    best = min(true, key=lambda g: math.hypot(g["x"] - goal["x"], g["y"] - goal["y"])
               + 0.5 * abs(wrap_angle(g["yaw"] - goal["yaw"])))
    return {"distance": math.hypot(best["x"] - goal["x"], best["y"] - goal["y"]),
            "heading_deg": math.degrees(abs(wrap_angle(best["yaw"] - goal["yaw"])))}


def _fit_record(res, st, n, sc) -> dict:
    d = res["dock"]
    rec = {"points": n, "seconds": st, "k": res["k"]["map"], "k_tried": _k_tried(res), "dock_found": bool(d["found"]),
           "goal_error": _goal_error(d["goal"] if d["found"] else None, sc),
           "warm_start": res["diagnostics"].get("em", {}).get("warm_start")}
    if res["method"] == "rjmcmc":
        rec["convergence"] = _convergence(res)
    return rec


def loop_pair(size: str, method: str, family: str, seed: int) -> dict | None:
    """The first two scans of a docking loop: the first cold, the second with and without ``previous``."""
    sc1 = simulated_scan(size, seed)
    res1, st1, n1, cmd = timed_fit(sc1.points, method=method, family=family, seed=seed)
    if cmd is None:
        return {"seed": seed, "first": _fit_record(res1, st1, n1, sc1), "second_with_previous": None,
                "note": "no dock planned in the first scan"}
    pose2 = execute(START, cmd, np.random.default_rng([seed, 11]))
    sc2 = simulated_scan(size, seed, pose=pose2)
    prev = move_components(res1["components"], cmd)
    goal = move_goal(res1["dock"]["goal"], cmd)
    res_p, st_p, n_p, _ = timed_fit(sc2.points, method=method, family=family, seed=seed + 1, previous=prev,
                                    prefer_goal=goal)
    res_n, st_n, n_n, _ = timed_fit(sc2.points, method=method, family=family, seed=seed + 1)
    return {"seed": seed, "phase": approach(res1["dock"]["goal"])["phase"],
            "first": _fit_record(res1, st1, n1, sc1), "second_with_previous": _fit_record(res_p, st_p, n_p, sc2),
            "second_without_previous": _fit_record(res_n, st_n, n_n, sc2),
            "ratio_to_first": st_p["total"] / st1["total"], "ratio_to_second_cold": st_p["total"] / st_n["total"]}


def run_loops(size: str, method: str, family: str, seeds) -> dict:
    pairs = [loop_pair(size, method, family, s) for s in seeds]
    ok = [p for p in pairs if p.get("second_with_previous") is not None]
    out = {"size": size, "method": method, "family": family, "pairs": pairs}
    if ok:
        out["ratio_to_first"] = _summary([p["ratio_to_first"] for p in ok])
        out["ratio_to_second_cold"] = _summary([p["ratio_to_second_cold"] for p in ok])
    return out


def closed_loops(method: str, family: str, seeds, size: str = "1k") -> dict:
    """``run_closed_loop`` on the jittered box-wall scenes of ``seeds``, with and without the warm start."""
    out = {"method": method, "family": family, "size": size}
    for use in (True, False):
        rows = []
        for s in seeds:
            t = time.perf_counter()
            r = run_closed_loop(make_scene("box-wall", s), seed=s, method=method, use_previous=use,
                                config=SIZES[size], fit_kwargs={"family": family})
            rows.append({"seed": s, "docked": bool(r["docked"]), "scans": r["scans"],
                         "seconds": time.perf_counter() - t, "final_distance_error": r.get("final_distance_error"),
                         "final_heading_error_deg": None if r.get("final_heading_error") is None
                         else math.degrees(r["final_heading_error"])})
        out["with_previous" if use else "without_previous"] = {
            "docked": sum(r["docked"] for r in rows), "loops": len(rows),
            "seconds_per_scan": sum(r["seconds"] for r in rows) / max(1, sum(r["scans"] for r in rows)), "rows": rows}
    return out


def _ms(x: float) -> str:
    return f"{x * 1e3:8.0f}"


def _print_case(c: dict) -> None:
    sh = " ".join(f"{k} {100 * c['share'][k]:4.1f}%" for k in STAGES)
    tot = c["stages"]["total"]
    print(f"{c['size']:>4} {c['method']:>6} {c['family']:>8} n={min(c['points'])}-{max(c['points'])}  "
          f"median {_ms(tot['median'])} ms  min {_ms(tot['min'])} ms  | {sh}", flush=True)
    for r in c["runs"]:
        if "convergence" in r:
            cv = r["convergence"]
            print(f"      seed {r['seed']}: R-hat(k) {cv['rhat_k']}, ESS(k) {cv['ess_k']}, R-hat(loglik) "
                  f"{cv['rhat_log_lik']:.3f}, ESS(loglik) {cv['ess_log_lik']:.0f}, {r['seconds']['total']:.1f} s",
                  flush=True)


def _print_loops(lp: dict) -> None:
    for p in lp["pairs"]:
        if p.get("second_with_previous") is None:
            print(f"  loop seed {p['seed']}: {p['note']}")
            continue
        f, w, c = p["first"], p["second_with_previous"], p["second_without_previous"]
        print(f"  loop seed {p['seed']} ({p['phase']}): first {_ms(f['seconds']['total'])} ms K{f['k_tried']} | "
              f"second+prev {_ms(w['seconds']['total'])} ms K{w['k_tried']} k={w['k']} err {w['goal_error']} | "
              f"second cold {_ms(c['seconds']['total'])} ms K{c['k_tried']} k={c['k']} err {c['goal_error']}",
              flush=True)
    if "ratio_to_first" in lp:
        print(f"{lp['size']:>4} {lp['method']:>6} {lp['family']:>8} loop: second+prev / first median "
              f"{lp['ratio_to_first']['median']:.2f}; second+prev / second cold median "
              f"{lp['ratio_to_second_cold']['median']:.2f} (min {lp['ratio_to_second_cold']['min']:.2f})", flush=True)


def _warm_up(cases, loops: bool) -> float:
    """Compile every kernel the cases use (one fit of each, RJMCMC with a few sweeps; a warm-started one too)."""
    t = time.perf_counter()
    for size, method, family in cases:
        sw = 20 if method == "rjmcmc" else None
        sc = simulated_scan(size, 999)
        res, _, _, cmd = timed_fit(sc.points, method=method, family=family, seed=999, sweeps=sw)
        if loops and cmd is not None:
            timed_fit(simulated_scan(size, 999, pose=execute(START, cmd, np.random.default_rng(0))).points,
                      method=method, family=family, seed=998, sweeps=sw,
                      previous=move_components(res["components"], cmd), prefer_goal=move_goal(res["dock"]["goal"], cmd))
    return time.perf_counter() - t


def _grid(a) -> list[tuple[str, str, str]]:
    sizes, methods, families = (a.sizes.split(","), a.methods.split(","), a.families.split(","))
    bad = [s for s in sizes if s not in SIZES]
    if bad:
        raise SystemExit(f"unknown sizes {bad} (known: {', '.join(SIZES)})")
    cases = []
    for m in methods:
        for f in families:
            for s in sizes:
                # RJMCMC on 15k points takes minutes a fit; the Gaussian family's RJ is a comparison at 1k only
                if m == "rjmcmc" and (s == "15k" and not a.rj_15k or f == "gaussian" and s != "1k"):
                    continue
                cases.append((s, m, f))
    return cases


def _args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="EM, patch, 1k points, one repetition, one loop (CI)")
    ap.add_argument("--sizes", default="1k,2k,15k")
    ap.add_argument("--methods", default="em,rjmcmc")
    ap.add_argument("--families", default="patch,gaussian")
    ap.add_argument("--reps", type=int, default=5, help="scans (seeds) per case")
    ap.add_argument("--rj-reps", type=int, default=3, help="scans (seeds) per RJMCMC case")
    ap.add_argument("--rj-15k", action="store_true", help="also RJMCMC on 15k points (minutes a fit)")
    ap.add_argument("--loops", type=int, default=5, help="docking-loop pairs per method and family (1k points)")
    ap.add_argument("--loop-sizes", default="1k,15k", help="scan sizes of the EM loops (RJMCMC's: 1k)")
    ap.add_argument("--closed-loop", type=int, default=10,
                    help="full closed loops per family (EM), with and without previous")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--out", type=Path, default=ROOT / "reports" / "latency.json")
    a = ap.parse_args(argv)
    if a.quick:
        a.sizes, a.methods, a.families, a.reps, a.rj_reps, a.loops, a.closed_loop = "1k", "em", "patch", 1, 1, 1, 0
        a.loop_sizes = "1k"
    return a


def main(argv=None) -> dict:
    a = _args(argv)
    cases = _grid(a)
    compile_s = _warm_up(cases, a.loops > 0)
    print(f"warm-up (compile, not counted): {compile_s:.1f} s", flush=True)
    rows = []
    for size, method, family in cases:
        n = a.rj_reps if method == "rjmcmc" else a.reps
        rows.append(run_case(size, method, family, range(a.seed, a.seed + n)))
        _print_case(rows[-1])
    loops = []
    for method, family in sorted({(m, f) for _, m, f in cases}):
        # RJMCMC's loops at 1k points only
        for size in (["1k"] if method == "rjmcmc" else a.loop_sizes.split(",")) if a.loops > 0 else []:
            n = max(1, min(a.loops, a.rj_reps)) if method == "rjmcmc" else a.loops
            loops.append(run_loops(size, method, family, range(a.seed, a.seed + n)))
            _print_loops(loops[-1])
    closed = []
    for family in a.families.split(","):
        if a.closed_loop > 0 and "em" in a.methods.split(","):
            closed.append(closed_loops("em", family, range(a.seed, a.seed + a.closed_loop)))
            c = closed[-1]
            print(f"closed loop em {family}: docked {c['with_previous']['docked']}/{c['with_previous']['loops']} with "
                  f"previous ({c['with_previous']['seconds_per_scan']:.2f} s a scan), "
                  f"{c['without_previous']['docked']}/{c['without_previous']['loops']} without "
                  f"({c['without_previous']['seconds_per_scan']:.2f} s a scan)", flush=True)
    report = {"benchmark": "latency", "quick": a.quick, "argv": sys.argv[1:] if argv is None else list(argv),
              "compile_seconds": compile_s, "cases": rows, "loops": loops, "closed_loops": closed,
              "sizes": {k: v.to_dict() for k, v in SIZES.items()},
              "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                          "load_average": list(os.getloadavg()), "note": "2 cores shared with other work"}}
    write_json(a.out, report)  # makes the folder
    print(f"wrote {a.out}")
    return report


if __name__ == "__main__":
    main()
