"""The benchmark suite (benchmarks/suite.py): metrics, a tiny run, its page, and the Dask executor."""

import html.parser
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import metrics, suite  # noqa: E402
from benchmarks.cases import strip_timing  # noqa: E402
from sim import simulate  # noqa: E402

TINY = ["--scenes", "2", "--methods", "em,em-patch,sklearn_gmm,ransac", "--loops", "0", "--k-max", "3", "--n-init", "1",
        "--rg-sweeps", "2000", "--speed-sweeps", "0", "--no-progress"]


# --------------------------------------------------------------------------- metrics


def _scene_with_walls():
    for s in range(7000, 7020):
        sc = simulate("random", seed=s)
        walls = [i for i, o in enumerate(sc.truth) if o["kind"] == "wall"
                 and any(f["n"] for f in metrics.true_faces(sc) if f["object"] == i)]
        if len(walls) >= 2:
            return sc, walls
    raise AssertionError("no scene with two walls")


def test_perfect_fit_from_truth_has_recall_and_precision_one():
    sc, _ = _scene_with_walls()
    m = metrics.face_metrics(sc, metrics.fit_from_truth(sc))
    assert m["faces"] >= 2
    assert m["recall"] == 1.0 and m["precision"] == 1.0 and m["f1"] == 1.0
    assert max(m["yaw_error_deg"]["wall"]) < 1e-9


def test_fit_missing_a_wall_has_recall_below_one():
    sc, walls = _scene_with_walls()
    m = metrics.face_metrics(sc, metrics.fit_from_truth(sc, drop_objects={walls[0]}))
    assert m["recall"] < 1.0
    assert m["found"] == m["faces"] - sum(f["object"] == walls[0] for f in metrics.true_faces(sc))
    assert m["precision"] == 1.0  # what is there is right


def test_a_rotated_or_shifted_plane_does_not_match():
    sc, walls = _scene_with_walls()
    fit = metrics.fit_from_truth(sc)
    fit.planes[0] = {**fit.planes[0], "yaw": (fit.planes[0]["yaw"] + math.radians(8)) % math.pi}
    assert metrics.face_metrics(sc, fit)["recall"] < 1.0
    fit = metrics.fit_from_truth(sc)
    f = next(f for f in metrics.true_faces(sc) if f["object"] == walls[0])
    c = np.asarray(fit.planes[0]["center"], float)
    c[:2] += 0.3 * f["normal"]
    fit.planes[0] = {**fit.planes[0], "center": c.tolist()}
    assert metrics.face_metrics(sc, fit)["recall"] < 1.0


def test_object_metrics_split_wall_is_one_match_and_one_false_object():
    sc, walls = _scene_with_walls()
    objs = [{"kind": t["kind"], "center": t["center"].tolist(), "yaw": t["yaw"], "probability": 0.9}
            for t in metrics.true_objects(sc)]
    m = metrics.object_metrics(sc, objs)
    assert all(m[k]["fp"] == 0 and m[k]["fn"] == 0 for k in metrics.KINDS)
    w = next(o for o in objs if o["kind"] == "wall")
    m2 = metrics.object_metrics(sc, objs + [dict(w, center=(np.asarray(w["center"]) + [0.1, 0, 0]).tolist())])
    assert m2["wall"]["tp"] == m["wall"]["tp"] and m2["wall"]["fp"] == 1


def test_a_wall_whose_middle_is_hidden_matches_a_detection_at_its_middle():
    """A wall joined across the shadow of a box in front has its centre where no return of it lies:
    it is still that wall (within 0.3 m of the wall itself); 0.5 m off its line it is not."""
    import copy

    sc, walls = _scene_with_walls()
    sc = copy.deepcopy(sc)
    i = max(walls, key=lambda j: sc.truth[j]["extent"][0])
    t = sc.truth[i]
    c = np.asarray(t["center"][:2], float)
    hidden = (sc.labels == i) & (np.linalg.norm(sc.points[:, :2] - c, axis=1) < 0.6)
    sc.labels[hidden] = -1
    at_middle = {"kind": "wall", "center": list(t["center"]), "yaw": t["yaw"], "probability": 0.9}
    assert metrics.object_metrics(sc, [at_middle])["wall"]["tp"] == 1
    nrm = np.array([-math.sin(t["yaw"]), math.cos(t["yaw"])])
    off = dict(at_middle, center=[*(c + 0.5 * nrm), t["center"][2]])
    assert metrics.object_metrics(sc, [off])["wall"]["tp"] == 0


def test_object_metrics_small_objects_are_dont_care():
    """A leg seen by fewer than OBJ_MIN_POINTS["leg"] returns: finding it is no hit and no false
    object, missing it no miss; the rule is accuracy.py's (one function for both benchmarks)."""
    sc = next(sc for sc in (simulate("random", seed=s) for s in range(7000, 7060))
              if any(o["kind"] == "leg" and 0 < o["n_points"] < metrics.OBJ_MIN_POINTS["leg"] for o in sc.truth))
    i = next(i for i, o in enumerate(sc.truth)
             if o["kind"] == "leg" and 0 < o["n_points"] < metrics.OBJ_MIN_POINTS["leg"])
    leg = {"kind": "leg", "center": list(sc.truth[i]["center"]), "yaw": None, "probability": 0.9}
    assert metrics.object_metrics(sc, [leg])["leg"] == {"tp": 0, "fp": 0,
                                                         "fn": sum(1 for o in sc.truth if o["kind"] == "leg"
                                                                   and o["n_points"] >= metrics.OBJ_MIN_POINTS["leg"])}
    assert metrics.object_metrics(sc, [])["leg"]["fn"] == metrics.object_metrics(sc, [leg])["leg"]["fn"]
    # 0.2 m off the axis it matches nothing: a false leg
    far = dict(leg, center=(np.asarray(leg["center"]) + [0.2, 0, 0]).tolist())
    assert metrics.object_metrics(sc, [far])["leg"]["fp"] == 1
    # and accuracy.py scores with the same function
    from benchmarks import accuracy

    assert accuracy.match_scene(sc, [leg])[0] == metrics.object_metrics(sc, [leg])


def test_yaw_from_normal():
    assert metrics.yaw_from_normal([0, 1, 0]) == pytest.approx(0.0)
    assert metrics.yaw_from_normal([-1, 0, 0]) == pytest.approx(math.pi / 2)
    assert metrics.yaw_from_normal([0, 0, 1]) is None  # a floor: not a vertical plane
    t = 2.0
    assert metrics.yaw_from_normal([-math.sin(t), math.cos(t), 0.05]) == pytest.approx(t)


# --------------------------------------------------------------------------- a tiny suite run


class _Tags(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.imgs = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(dict(attrs).get("src", ""))


def _check_page(text):
    assert text.startswith("<!DOCTYPE html>")
    assert "Content-Security-Policy" in text
    p = _Tags()
    p.feed(text)
    assert not {"script", "link", "iframe", "object", "embed"} & set(p.tags)
    assert p.imgs and all(s.startswith("data:image/png;base64,") for s in p.imgs)
    low = text.lower()
    assert "http://" not in low and "https://" not in low and "<script" not in low


def test_tiny_suite_run_writes_json_and_page(tmp_path):
    js, hp = tmp_path / "b.json", tmp_path / "b.html"
    suite.main(TINY + ["--workers", "1", "--json", str(js), "--html", str(hp)])
    doc = json.loads(js.read_text())
    for k in suite.REQUIRED_KEYS:
        assert k in doc, k
    assert doc["schema"] == suite.SCHEMA and doc["scenes"] == [7000, 7001]
    assert set(doc["methods"]) == {"em", "em-patch", "sklearn_gmm", "ransac"}
    for m, d in doc["methods"].items():
        assert d["status"] == "ok", (m, d["reason"])
        s = d["summary"]
        assert s["n_ok"] == 2 and 0 <= s["face_f1"] <= 1 and len(s["seconds_values"]) == 2
        assert all(1 <= k for k in s["k_values"])
    assert doc["methods"]["em"]["summary"]["k_median"] <= 3
    assert doc["methods"]["em-patch"]["summary"]["k_limit"] == 3  # the patch family, bayesdock fit's default
    assert "patch family" in doc["methods"]["em-patch"]["label"]
    assert len(doc["cases"]) == 8
    assert doc["rg1997"]["rows"] and 0 <= doc["rg1997"]["tv_to_table1"] <= 1
    assert doc["em_speed"]["rows"]
    _check_page(hp.read_text(encoding="utf-8"))


def test_process_pool_gives_the_serial_results():
    st = suite.settings_for(suite.argparse.Namespace(quick=True, k_max=3, n_init=1, rj_chains=None, rj_sweeps=None))
    cases = suite.make_cases([7000, 7001], ["sklearn_gmm", "ransac"], 0, st)
    pooled = suite.run_local(cases, workers=2, progress=False)
    serial = suite.run_local(cases, workers=1, progress=False)
    assert [r["status"] for r in pooled] == ["ok"] * 4
    assert strip_timing(pooled) == strip_timing(serial)


def test_page_escapes_strings(tmp_path):
    from reports.benchmarks_page import build_benchmarks_page

    doc = {"schema": suite.SCHEMA, "settings": {"scenes": 1, "k_max": "<b>x</b>"}, "notes": ["<script>x</script>"],
           "methods": {"rjmcmc": {"label": "<i>rj</i>", "status": "unavailable",
                                  "reason": "ImportError: <script>alert(1)</script>",
                                  "summary": {"n_ok": 0, "n_cases": 1}}}}
    out = build_benchmarks_page(doc, tmp_path / "p.html")
    text = out.read_text(encoding="utf-8")
    assert "<script" not in text.lower() and "&lt;script&gt;" in text and "<i>rj" not in text


# --------------------------------------------------------------------------- Dask


@pytest.mark.filterwarnings("ignore")  # the cluster's own start-up chatter, not our code
def test_dask_cluster_gives_the_local_results(tmp_path):
    distributed = pytest.importorskip("distributed",
                                      reason="dask.distributed is not installed (pip install bayesdock[bench])")
    args = ["--scenes", "1", "--methods", "em,sklearn_gmm,ransac", "--loops", "0", "--k-max", "3",
            "--n-init", "1", "--rg-sweeps", "0", "--speed-sweeps", "0", "--no-progress"]
    local = suite.main(args + ["--workers", "1", "--json", str(tmp_path / "l.json"),
                               "--html", str(tmp_path / "l.html")])
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        remote = suite.main(args + ["--dask", cluster.scheduler_address, "--json", str(tmp_path / "d.json"),
                                    "--html", str(tmp_path / "d.html")])
    assert remote["executor"].startswith("dask")
    assert [c["status"] for c in remote["cases"]] == ["ok"] * 3
    assert strip_timing(remote["cases"]) == strip_timing(local["cases"])


def test_rjmcmc_unavailable_is_reported_not_fatal(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "samplers.rjmcmc", None)  # any import of it raises ImportError
    doc = suite.main(["--scenes", "1", "--methods", "rjmcmc,ransac", "--loops", "0", "--rg-sweeps", "0",
                      "--speed-sweeps", "5", "--workers", "1", "--no-progress",
                      "--json", str(tmp_path / "u.json"), "--html", str(tmp_path / "u.html")])
    rj = doc["methods"]["rjmcmc"]
    assert rj["status"] == "unavailable" and "samplers.rjmcmc" in rj["reason"]
    assert doc["methods"]["ransac"]["status"] == "ok"
    assert doc["sweeps_per_second"]["plane3d"]["status"] == "unavailable"
    assert "unavailable" in (tmp_path / "u.html").read_text(encoding="utf-8")


def test_a_broken_pipeline_stage_still_scores_the_em_planes(tmp_path, monkeypatch):
    import bayesdock.pipeline

    def broken(*a, **k):
        raise RuntimeError("classifier being rewritten")

    monkeypatch.setattr(bayesdock.pipeline, "_interpret", broken)
    doc = suite.main(["--scenes", "1", "--methods", "em", "--loops", "0", "--k-max", "2", "--n-init", "1",
                      "--rg-sweeps", "0", "--speed-sweeps", "0", "--workers", "1", "--no-progress",
                      "--json", str(tmp_path / "e.json"), "--html", str(tmp_path / "e.html")])
    em = doc["methods"]["em"]
    assert em["status"] == "partial" and "classifier being rewritten" in em["reason"]
    assert em["summary"]["n_ok"] == 1 and em["summary"]["object"] is None


def test_calibration_scores_known_cases():
    from benchmarks.domain_shift import calibration

    perfect = calibration(np.array([0.0, 0.0, 1.0, 1.0]), np.array([0, 0, 1, 1]))
    assert perfect["brier"] == 0.0 and perfect["ece"] == 0.0
    # p = 0.8 everywhere, 8 of 10 true: calibrated (ECE 0), Brier 0.16
    c = calibration(np.full(10, 0.8), np.array([1] * 8 + [0] * 2))
    assert c["ece"] == pytest.approx(0.0) and c["brier"] == pytest.approx(0.16)
    # p = 0.9 everywhere, half true: ECE 0.4
    assert calibration(np.full(4, 0.9), np.array([1, 0, 1, 0]))["ece"] == pytest.approx(0.4)
    assert calibration(np.zeros(0), np.zeros(0))["n"] == 0


def test_domain_shift_scores_a_scene_and_its_summary():
    from benchmarks import domain_shift as ds

    row = ds.scene_row("train", 5003, "em", None, False)
    assert set(row["counts"]) == set(metrics.KINDS) and row["truths"]
    assert all(0.0 <= p <= 1.0 and y in (0, 1) for p, y in row["calibration"])
    s = ds.summarise([row])
    assert s["n_scenes"] == 1 and "calibration" in s and s["dock"]["scenes_with_dockable_box"] == row["dockable"]
    if row["dockable"] and row.get("goal_pos_err_m") is not None:
        assert s["dock"]["success"] == int(row["goal_pos_err_m"] <= ds.DOCK_TOL_M
                                           and row["goal_yaw_err_deg"] <= ds.DOCK_TOL_DEG)
    assert "F1 box" in ds.table({"one": s})
    if "goal_sd_m" in row:  # how sure the planner was: its sd is reported, and the coverage counts it
        assert row["goal_sd_m"] > 0
        assert s["dock"]["goal_within_2sd"] == float(row["goal_pos_err_m"] <= 2 * row["goal_sd_m"])


def test_the_domain_shift_card_names_each_runs_seeds_and_its_closed_loop():
    from internals import _domain_table

    runs = {"em shifted": {"per_kind": {"wall": {"f1": 0.98}}, "seeds": "6000-6029",
                           "closed_loop": {"n": 20, "docked": 19, "max_scans": 6}},
            "em shifted 6060-6089": {"per_kind": {}, "seeds": "6060-6089"}}
    html = _domain_table({"runs": runs, "source": "reports/domain_shift.json"})
    assert "em shifted 6000-6029" in html and "em shifted 6060-6089</th>" in html
    assert "6060-6089 6060-6089" not in html and "19 / 20" in html and "closed loop docked" in html
    assert "closed loop docked (≤ 6 scans)" in html  # the loops' own limit, from the summary


def test_the_error_listing_names_each_false_detection_and_miss_with_its_components():
    from benchmarks import domain_shift as ds
    from sim import simulate

    sc = simulate("random", 5003)
    res, X = ds.fit_scene(sc, "train_5003", "em", None)
    counts, _, det = metrics.match_objects(sc, res["objects"])
    # a wall found turned into a box: a false box and a missed wall, both made of its components
    i = next(i for i, t in det.items() if res["objects"][i]["kind"] == "wall" and sc.truth[t]["kind"] == "wall")
    res["objects"][i]["kind"] = "box"
    counts, _, det = metrics.match_objects(sc, res["objects"])
    errs = ds.error_anatomy(sc, res, X, det)
    assert len(errs) == sum(counts[k][x] for k in metrics.KINDS for x in ("fp", "fn"))
    false = next(e for e in errs if e["error"] == "false" and e["object"] == i)
    missed = [e for e in errs if e["error"] == "missed" and e["kind"] == "wall"]
    assert false["nearest_truth"]["kind"] == "wall" and false["nearest_truth"]["yaw_error_deg"] < 10
    assert {c["component"] for c in false["components"]} == set(res["objects"][i]["components"])
    t_i = false["nearest_truth"]["index"]
    miss = next(e for e in missed if e["truth"] == t_i)
    # every return of the missed wall is in its components or in junk
    assert sum(c["truth"].get(f"wall{t_i}", 0) for c in miss["components"]) + miss["junk"] == \
        int(np.sum(ds._truth_of_points(sc, X) == t_i))
    c = false["components"][0]
    assert c["label_probs"] and c["width"] > 0 and "side" in c
    text = ds.format_errors("train", 5003, errs)
    assert "false box" in text and f"missed wall {t_i}" in text


def test_surface_count_summary_counts_convergence_and_the_between_k_acceptance():
    from benchmarks.surface_count import summarise

    def row(k, rhat, ess, sec, acc):
        return {"k": k, "posterior": {k: 1.0}, "n_points": 1000, "seconds": sec, "rhat_k": rhat, "ess_k": ess,
                "rhat_log_lik": 1.0, "in_range": k == 3, "within_one": abs(k - 3) <= 1,
                "mass_in_range": float(k == 3), "acceptance": acc}

    cases = [{"methods": {"rjmcmc": {**row(3, 1.0, 6000, 20.0, {"split": 0.0, "merge": 0.0, "birth": 0.002,
                                                                  "death": 0.004}), "chain_start_k": [3, 4, 3, 3]}}},
             {"methods": {"rjmcmc": row(4, 2.5, 5, 40.0, {"split": 0.01, "merge": 0.0, "birth": 0.0, "death": 0.0})}},
             # a scene where no merge was tried: its NaN stays out of the mean
             {"methods": {"rjmcmc": row(3, 1.0, 6000, 20.0, {"split": 0.005, "merge": float("nan"), "birth": 0.001,
                                                              "death": 0.002})}}]
    s = summarise(cases, ["rjmcmc"])["rjmcmc"]
    assert s["in_range"] == pytest.approx(2 / 3) and s["within_one"] == 1.0
    assert s["convergence_scenes"] == 3 and s["converged_within_30s"] == 2 and s["chains_disagree_on_k"] == 1
    # two scenes agree; only the first had chains started at different K (the third's rows carry no starts)
    assert s["chains_agree_on_k"] == 2 and s["chains_agree_from_different_k"] == 1
    acc = dict(s["between_k_acceptance"])
    assert math.isnan(acc.pop("jump"))  # the mode jump never ran (off by default): NaN, not 0
    assert acc == pytest.approx({"split": 0.005, "merge": 0.0, "birth": 0.001, "death": 0.002})


def _fake_nmix(tmp_path):
    """A stand-in for Green's Nmix: checks its arguments, reads <stem>.dat, writes <stem>/1.k."""
    exe = tmp_path / "Nmix"
    exe.write_text(f"""#!{sys.executable}
import sys
from pathlib import Path
n, nb, stem = sys.argv[1:]
assert n.startswith("-n") and nb == "-nb0" and Path(stem + ".dat").is_file() and Path(stem).is_dir()
p = [0.0, 0.2, 0.5, 0.3] + [0.0] * 26
Path(stem, "1.k").write_text(" ".join(f"{{v:.6f}}" for v in p) + "\\n")
""")
    exe.chmod(0o755)
    return exe


@pytest.mark.parametrize("with_nmix", [False, True])
def test_rj1d_speed_quick_times_the_whole_command(tmp_path, monkeypatch, capsys, with_nmix):
    from benchmarks import rj1d_speed

    if with_nmix:
        monkeypatch.setenv("NMIX", str(_fake_nmix(tmp_path)))
    else:
        monkeypatch.delenv("NMIX", raising=False)
    out = tmp_path / "rj1d_speed.json"
    data, repeats = (["galaxy"], 2) if with_nmix else (["galaxy", "enzyme"], 1)
    doc = rj1d_speed.main(["--sweeps", "300", "--repeats", str(repeats), "--data", *data, "--out", str(out)])
    text = capsys.readouterr().out
    assert json.loads(out.read_text())["schema"] == "bayesdock.bench.rj1d_speed/2"
    assert doc["nmix_measured"] is with_nmix and [r["data"] for r in doc["rows"]] == data
    for r in doc["rows"]:
        assert len(r["ours_wall"]["all"]) == len(r["kernel"]["all"]) == len(r["startup"]["all"]) == repeats
        assert r["ours_wall"]["min"] > r["kernel"]["min"] > 0 and r["startup"]["min"] > 0
        assert r["ratio_wall_median"] == pytest.approx(r["ours_wall"]["median"] / r["nmix_wall"]["median"])
        assert sum(r["k_posterior"].values()) == pytest.approx(1.0)
        assert len(r["nmix_wall"]["all"]) == (repeats if with_nmix else 0)
        assert ("tv_nmix" in r) is with_nmix
    assert "tv_table1" in doc["rows"][0]
    if with_nmix:
        assert "measured in this run" in text and "NOT MEASURED" not in text
        assert doc["rows"][0]["nmix_k_posterior"] == {2: 0.2, 3: 0.5, 4: 0.3}
    else:
        assert "NOT MEASURED IN THIS RUN" in text
        assert doc["rows"][1]["nmix_wall"]["median"] == pytest.approx(2.7 * 300 / 200_000)


def test_latency_quick_times_every_stage_and_the_loops_warm_start(tmp_path):
    """benchmarks/latency.py --quick: a 1k-point scan's stages and their shares, and a docking loop's
    second scan fitted with and without previous (counts asserted, not times)."""
    from benchmarks import latency

    out = tmp_path / "latency.json"
    rep = latency.main(["--quick", "--out", str(out)])
    assert json.loads(out.read_text())["benchmark"] == "latency"
    (case,) = rep["cases"]
    assert (case["size"], case["method"], case["family"]) == ("1k", "em", "patch")
    assert 800 <= min(case["points"]) <= max(case["points"]) <= 1300
    assert sum(case["share"].values()) == pytest.approx(1.0)
    assert case["stages"]["em"]["median"] > 0 and case["stages"]["rjmcmc"]["median"] == 0
    (pair,) = rep["loops"][0]["pairs"]
    warm, cold = pair["second_with_previous"], pair["second_without_previous"]
    assert warm["warm_start"]["from_k"] == pair["first"]["k"] and cold["warm_start"] is None
    assert len(warm["k_tried"]) < len(cold["k_tried"]) and warm["dock_found"] == cold["dock_found"]
    assert pair["ratio_to_second_cold"] > 0


def test_refcounts_names_the_kernel_each_return_address_lies_in():
    """benchmarks/refcounts.py's attribution: a slot's address is the base plus the slot times the
    grain, and it belongs to the function whose code holds it (past every function or past the
    histogram: '?')."""
    from benchmarks import refcounts

    g = 1 << refcounts.GRAIN_BITS
    base = 0x10000
    functions = [(base, "_ZN8samplers8families5patch9footprint14column_visibleB3v59B40c8tJTIeFIjxB2"),
                 (base + 64 * g, "cfunc._ZN8samplers8families5patch10normaliser2_sB3v60B40c8"),
                 (base + 100 * g, "_ZN9bayesdock2em6e_step12_estep_chunkB2v6B98c8")]
    hist = np.zeros((2, 1 << 10), dtype=np.int32)
    hist[0, 3] = 5                        # inside column_visible
    hist[1, 70] = 7                       # inside the normaliser's wrapper
    hist[0, 100] = 2                      # the last function's first bytes
    hist[1, hist.shape[1] - 1] = 11       # the overflow slot
    got = refcounts.attribute(hist, base, functions)
    assert got[("samplers.families.patch.footprint.column_visible", "inc")] == 5
    assert got[("cfunc.samplers.families.patch.normaliser._s", "dec")] == 7
    assert got[("bayesdock.em.e_step._estep_chunk", "inc")] == 2
    assert got[("?", "dec")] == 11
    assert sum(got.values()) == 25


def test_rj1d_moves_times_the_samplers_own_chain():
    """benchmarks/rj1d_moves.py writes the sweep out again to read the counter between the moves: it
    must stay the sampler's sweep (the same draws, so the same state after the same sweeps as
    ``run_sweeps``), or its shares describe another loop."""
    from benchmarks import rj1d_moves
    from samplers.families import normal1d as nd
    from samplers.families.normal1d.layout import Consts, Trace
    from samplers.families.normal1d.sweep import init_state, new_state, run_sweeps

    y = nd.read_data(rj1d_moves.DATA / "galaxy.dat")
    pri = nd.Normal1dPriors.from_data(y).validate()
    cst = Consts(y, pri.as_array(), int(pri.k_max), 1.0, 0)
    sweeps = 3000
    ends = []
    for timed in (False, True):
        st, wk = new_state(y.size, cst.kmax)
        rng = np.random.default_rng(4)
        beta = init_state(rng, cst, st)
        if timed:
            acc = np.zeros(10, dtype=np.int64)
            cur, beta = rj1d_moves.timed_sweeps(rng, cst, st, wk, 0, beta, sweeps, acc)
            assert acc[:7].min() > 0 and acc[9] >= sweeps        # every move timed, k summed
        else:
            tr = Trace(k=np.zeros(sweeps, np.int16), k_empty=np.zeros(sweeps, np.int16), loglik=np.zeros(sweeps),
                       beta=np.zeros(sweeps), mu_bar=np.zeros(sweeps), sum_prec=np.zeros(sweeps),
                       move=np.zeros((sweeps, 2), np.int8), accepted=np.zeros((sweeps, 3), np.bool_),
                       log_ratio=np.zeros((sweeps, 2)))
            cur, beta = run_sweeps(rng, cst, st, wk, 0, beta, (sweeps, 0), tr)
        k = int(st.K[cur])
        ends.append((k, st.MU[cur, :k].copy(), st.Z[cur].copy(), beta, rng.random()))
    (k0, mu0, z0, b0, u0), (k1, mu1, z1, b1, u1) = ends
    assert k0 == k1 and np.array_equal(z0, z1) and np.array_equal(mu0, mu1) and b0 == b1 and u0 == u1
