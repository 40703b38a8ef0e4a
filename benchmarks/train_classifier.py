"""Train the component classifier from labelled simulated scenes (reproducible).

    python benchmarks/train_classifier.py [--seeds 1000-1399] [--cache DIR] [--out bayesdock/data/classifier.json]

For every seed in the TRAINING range (default 1000–1199; the accuracy benchmark
uses 5000+, never these) the script simulates ``sim.simulate("random", seed)``
(plus the named scenes ``box-wall``, ``corner-box``, ``clutter``, ``legs``
jittered with seeds 1000–1019, for more boxes, corners and legs, and the
360-degree rooms ``sim.simulate("room", seed)`` for seeds 1000–1059, seen by
the sensors of :data:`ROOM_SENSORS`: long floor-to-ceiling walls all around,
as in the real scans),
fits EM exactly as ``bayesdock fit --method em --seed 0`` does
(:func:`bayesdock.pipeline.fit_scan`, interpretation switched off), assigns each
point to its most responsible component and labels every component from the
simulator's truth:

* its points (spurious returns left out) are grouped by physical surface: a
  wall; a box face *orientation* (faces 0/2 and 1/3 of a box share an
  orientation); a leg;
* if the largest group holds at least ``PURITY`` (75 %) of the points the
  label is that object's kind (``wall``, ``box``, ``leg``), otherwise
  ``error`` (the component spans two objects, or two faces of a box at
  different yaws: the paper's Figure-3 clustering error); a component made
  mostly of spurious returns (or with fewer than 3 object points) is ``error``.

Features are :func:`bayesdock.classify.component_features`; the model is
:meth:`bayesdock.classify.Classifier.fit` (per class a Gaussian mixture of
1..--max-terms full-covariance terms chosen by BIC (default 2: with the rooms the walls
are two populations, short walls in front and long tall walls all around; with one
term per class the canonical box-wall scene's box face falls below the p(box) > 0.8
that ``tests/unit/test_classify.py::test_box_in_box_wall_is_box`` asks for, at about the same
2-fold CV accuracy, which the script prints; scikit-learn at training time only),
shrunk covariances, smoothed class-frequency priors, temperature fitted to
the labels).  The script also prints a 2-fold (even/odd seed) cross-validated
confusion matrix.  ``--cache DIR`` keeps each EM fit as JSON so re-training
after a feature change does not refit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bayesdock.result import LABELS  # noqa: E402

PURITY = 0.75
TRAIN_SEEDS = (1000, 1200)


def parse_seeds(s: str) -> list[int]:
    """``"1000-1399"`` or ``"1,2,5-7"`` -> list of ints (ranges inclusive)."""
    out = []
    for part in s.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def patch_code_digest() -> str:
    """Eight hex digits of a hash of the patch family's sources and the preprocessing's, sensor's and
    priors' (the cache key of its fits: a cached fit from other code is not reused)."""
    import hashlib

    h = hashlib.sha256()
    files = sorted((ROOT / "samplers" / "families" / "patch").rglob("*.py"))
    files += [ROOT / "bayesdock" / "preprocess.py", ROOT / "bayesdock" / "sensor.py", ROOT / "bayesdock" / "priors.py"]
    for f in files:
        h.update(f.read_bytes())
    return h.hexdigest()[:8]


def em_fit(sc, seed_key: str, cache: Path | None, fit_seed: int = 0, thickness: str | None = None,
           k_max: int | None = None, family: str = "gaussian") -> dict:
    """RESULT dict of ``fit_scan(points, method="em", seed=fit_seed)`` without interpretation (cached).

    ``thickness``: EM's component family (default: the pipeline's ``EM_THICKNESS``);
    ``k_max``: the largest K (default: ``PlanePriors``'; the cache file names a non-default one).
    """
    import bayesdock.pipeline as P
    from bayesdock.priors import PlanePriors
    from bayesdock.result import read_json, write_json

    thickness = thickness or P.EM_THICKNESS
    priors = PlanePriors() if k_max is None else PlanePriors(k_max=int(k_max))
    suffix = "em" if thickness == "fixed" else f"em_{thickness}"
    if priors.k_max != PlanePriors().k_max:
        suffix += f"_k{priors.k_max}"
    if family == "patch":  # keyed by the family's code: a cached fit from older kernels is not reused
        suffix, priors = f"em_patch_{patch_code_digest()}", None
    path = None if cache is None else Path(cache) / f"{seed_key}_{suffix}.json"
    if path is not None and path.exists():
        return read_json(path)
    if family == "patch":  # as bayesdock fit --no-preprocess --method em: the sensor read off the scan
        res = P.fit_scan(sc.points, method="em", seed=fit_seed, family="patch", interpret=False)
    else:
        res = P.fit_scan(sc.points, method="em", seed=fit_seed, em_thickness=thickness, priors=priors,
                         family="gaussian", interpret=False)
    if path is not None:
        write_json(path, res)
    return json.loads(json.dumps(_plain(res)))


def _plain(res):
    from bayesdock.result import to_jsonable

    return to_jsonable(res)


def truth_label(sc, idx: np.ndarray) -> tuple[str, dict]:
    """Label of a component from the truth of its points (see the module doc)."""
    L = sc.labels[idx]
    Fc = sc.faces[idx]
    obj = L >= 0
    info = {"n": int(idx.size), "n_spurious": int(np.sum(L == -1))}
    if obj.sum() < 3 or obj.sum() < 0.5 * idx.size:
        info["why"] = "spurious"
        return "error", info
    groups = Counter()
    for o, f in zip(L[obj], Fc[obj], strict=True):
        t = sc.truth[o]
        if t["kind"] == "box":
            groups[(int(o), int(f) % 2 if f < 4 else 4)] += 1
        else:
            groups[(int(o), 0)] += 1
    (o, g), top = groups.most_common(1)[0]
    purity = top / obj.sum()
    info.update(object=o, purity=float(purity), groups=len(groups))
    if purity < PURITY:
        info["why"] = "mixed"
        return "error", info
    return sc.truth[o]["kind"], info


#: sensors of the room scenes, by seed: (horizontal step deg, range noise sd m); the real
#: scans' sensors are not the simulator's default (a VLP-16 steps 0.1-0.4 deg)
ROOM_SENSORS = ((0.2, 0.01), (0.5, 0.015), (0.33, 0.025), (0.2, 0.02), (0.5, 0.01))


def training_scan(name: str, seed: int):
    """A training scene: ``random`` or ``room`` with ``seed``, or a named scene jittered by ``seed``.

    Rooms are seen all around, by a sensor from :data:`ROOM_SENSORS` (by seed).
    """
    from sim import LidarConfig, simulate

    if name == "random":
        return simulate("random", seed), f"random_{seed}"
    if name == "room":
        hres, sd = ROOM_SENSORS[seed % len(ROOM_SENSORS)]
        cfg = LidarConfig(hfov_deg=360.0, hres_deg=hres, range_sd=sd)
        return simulate("room", seed, config=cfg), f"room_{seed}"
    return simulate(name, seed, jitter=True), f"{name}-j_{seed}"


def scene_rows(seed: int, cache: Path | None, name: str = "random", thickness: str | None = None,
               family: str = "gaussian"):
    """Feature rows and truth labels of every component of one training scene.

    The features are the pipeline's (:func:`bayesdock.classify.features_of`: a
    free-thickness component is summarised as the fixed family first).
    """
    from bayesdock.classify import assign_points, features_of

    sc, key = training_scan(name, seed)
    res = em_fit(sc, key, cache, thickness=thickness, family=family)
    comps = res["components"]
    lab = assign_points(sc.points, comps, res.get("junk_weight", 0.05), res.get("diagnostics"))
    F = list(features_of(sc.points, comps, lab, res.get("diagnostics")))
    y, info = [], []
    for j, c in enumerate(comps):
        idx = np.flatnonzero(lab == j)
        lbl, inf = truth_label(sc, idx)
        y.append(lbl)
        info.append(dict(inf, seed=seed, component=j))
    return F, y, info


def confusion(y_true, y_pred, labels=LABELS):
    """Confusion counts as {true: {pred: n}}."""
    return {t: {p: int(sum(1 for a, b in zip(y_true, y_pred, strict=True) if a == t and b == p)) for p in labels}
            for t in labels}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default=f"{TRAIN_SEEDS[0]}-{TRAIN_SEEDS[1] - 1}")
    ap.add_argument("--named", default="box-wall,corner-box,clutter,legs",
                    help="named scenes added, jittered by --named-seeds ('' for none)")
    ap.add_argument("--named-seeds", default=f"{TRAIN_SEEDS[0]}-{TRAIN_SEEDS[0] + 19}")
    ap.add_argument("--rooms", default=f"{TRAIN_SEEDS[0]}-{TRAIN_SEEDS[0] + 59}",
                    help="seeds of the 360-degree room scenes (sim.simulate('room', seed); '' for none)")
    ap.add_argument("--cache", default=None, help="folder for cached EM fits")
    ap.add_argument("--out", default=str(ROOT / "bayesdock" / "data" / "classifier.json"))
    ap.add_argument("--shrink", type=float, default=0.1)
    ap.add_argument("--prior-power", type=float, default=0.5)
    ap.add_argument("--max-terms", type=int, default=2, help="most mixture terms per class")
    ap.add_argument("--thickness", choices=("fixed", "free"), default=None,
                    help="the Gaussian family's thickness (default: bayesdock fit --method em's)")
    ap.add_argument("--family", choices=("gaussian", "patch"), default="gaussian",
                    help="the component family of the fits (patch: writes bayesdock/data/classifier_patch.json)")
    a = ap.parse_args(argv)
    if a.family == "patch" and a.out == str(ROOT / "bayesdock" / "data" / "classifier.json"):
        a.out = str(ROOT / "bayesdock" / "data" / "classifier_patch.json")
    import bayesdock.pipeline as P

    thickness = a.thickness or P.EM_THICKNESS
    from bayesdock.classify import FEATURES, Classifier

    seeds = parse_seeds(a.seeds)
    named = [n for n in a.named.split(",") if n.strip()]
    nseeds = parse_seeds(a.named_seeds) if named else []
    rooms = parse_seeds(a.rooms)
    if any(s >= 5000 for s in seeds + nseeds + rooms):
        print("refusing to train on seeds >= 5000 (the benchmark's)", file=sys.stderr)
        return 2
    cache = Path(a.cache) if a.cache else None
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    F, y, seed_of = [], [], []
    scenes = ([("random", s) for s in seeds] + [(n, s) for s in nseeds for n in named]
              + [("room", s) for s in rooms])
    for i, (n, s) in enumerate(scenes):
        f, lbl, _ = scene_rows(s, cache, n, thickness=thickness, family=a.family)
        F += f
        y += lbl
        seed_of += [i] * len(lbl)
    F = np.array(F)
    y = np.array(y)
    seed_of = np.array(seed_of)
    counts = {c: int(np.sum(y == c)) for c in LABELS}
    print(f"{len(scenes)} scenes, {len(y)} components: {counts}  ({time.perf_counter() - t0:.0f} s)")
    # 2-fold cross-validation by scene parity
    pred = np.empty(len(y), dtype=object)
    for fold in (0, 1):
        tr = seed_of % 2 != fold
        m = Classifier.fit(F[tr], y[tr], shrink=a.shrink, prior_power=a.prior_power, max_terms=a.max_terms)
        P = m.predict_proba(F[~tr])
        pred[~tr] = [m.labels[i] for i in P.argmax(axis=1)]
    cm = confusion(list(y), list(pred))
    acc = float(np.mean(pred == y))
    print(f"2-fold CV accuracy {acc:.3f}")
    print("true\\pred " + " ".join(f"{c:>6}" for c in LABELS))
    for t in LABELS:
        print(f"{t:>9} " + " ".join(f"{cm[t][p]:>6}" for p in LABELS))
    meta = {"trained_on": f"sim.simulate('random', seed) for seeds {a.seeds}"
                          + (f" and sim.simulate(name, seed, jitter=True) for {', '.join(named)} with seeds "
                             f"{a.named_seeds}" if named else "")
                          + (f" and sim.simulate('room', seed) (360 deg, sensors ROOM_SENSORS) for seeds {a.rooms}"
                             if rooms else "")
                          + (f"; EM as bayesdock fit --method em --seed 0 --family gaussian --thickness {thickness}"
                             if a.family == "gaussian" else
                             "; EM as bayesdock fit --method em --seed 0 --family patch --no-preprocess"),
            "thickness": thickness, "family": a.family,
            "n_scenes": len(scenes), "n_components": int(len(y)), "class_counts": counts,
            "purity": PURITY, "shrink": a.shrink, "max_terms": a.max_terms, "prior_power": a.prior_power,
            "cv2_accuracy": acc, "cv2_confusion": cm, "script": "benchmarks/train_classifier.py"}
    model = Classifier.fit(F, y, shrink=a.shrink, prior_power=a.prior_power, max_terms=a.max_terms, meta=meta)
    model.meta["temperature_fitted"] = model.temperature
    model.save(a.out)
    print(f"wrote {a.out} (features {len(FEATURES)}, T={model.temperature:.2f}, "
          f"priors { {c: round(v, 3) for c, v in model.prior.items()} })")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
