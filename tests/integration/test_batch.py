"""``bayesdock batch``: one RESULT.json per scan or bag frame, equal to ``fit``'s, a summary, bad inputs
named without stopping the batch, resuming, and the same results on a Dask cluster."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from helpers import without_times

from bayesdock.batch import BatchSettings, frames_of, run_batch
from bayesdock.cli import main
from sim import simulate


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch-scans")
    paths = []
    for s in (1, 2):
        p = d / f"s{s}.npz"
        simulate("box-wall", seed=s).save(p)
        paths.append(p)
    return paths


def _fit_part(res: dict) -> dict:
    """A result without its wall times and without what says where it came from."""
    res = without_times(res)
    for k in ("batch", "scan"):
        res["diagnostics"].pop(k, None)
    return res


def _rows(out):
    with open(out / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_batch_fits_each_scan_as_fit_does_names_bad_inputs_and_resumes(scans, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z\n")
    out = tmp_path / "out"
    args = ["batch", *map(str, scans), str(bad), "--method", "em", "--out", str(out)]
    assert main([*args, "--workers", "2"]) == 2  # a bad input: exit status 2, the others fitted
    rows = _rows(out)
    assert [r["name"] for r in rows] == ["s1", "s2", "bad"]
    assert [r["status"] for r in rows] == ["fitted", "fitted", "bad input"]
    assert "bad.csv" in rows[2]["error"] and "header only" in rows[2]["error"]
    assert not (out / "bad.json").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fitted"] == 2 and summary["bad_input"] == 1 and summary["executor"] == "2 local processes"
    # each result is the one `fit` writes for that scan with the same options
    single = tmp_path / "single.json"
    assert main(["fit", str(scans[1]), "--method", "em", "--out", str(single)]) == 0
    one = json.loads(single.read_text())
    assert _fit_part(json.loads((out / "s2.json").read_text())) == _fit_part(one)
    assert rows[1]["k"] == str(one["k"]["map"]) and rows[1]["dock"] == ("found" if one["dock"]["found"] else "refused")
    assert "s1" in capsys.readouterr().out  # the table on stdout

    # a rerun keeps what is done and refits nothing
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "s1.json", out / "s2.json")}
    assert main([*args, "--workers", "2"]) == 2
    assert [r["status"] for r in _rows(out)] == ["kept", "kept", "bad input"]
    assert {p.name: p.stat().st_mtime_ns for p in (out / "s1.json", out / "s2.json")} == stamps
    # other settings into the same folder: refused, one line naming the file, nothing touched
    capsys.readouterr()
    assert main(["batch", str(scans[0]), "--method", "em", "--seed", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "s1.json" in err and "not made by this batch with these settings" in err
    assert {p.name: p.stat().st_mtime_ns for p in (out / "s1.json", out / "s2.json")} == stamps


def test_batch_on_a_dask_cluster_gives_the_local_results(scans, tmp_path):
    distributed = pytest.importorskip("distributed")
    frames = frames_of([scans[0]])
    settings = BatchSettings(method="em")
    local = run_batch(frames, settings, tmp_path / "local", workers=1, progress=False, log=lambda line: None)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = run_batch(frames, settings, tmp_path / "dask", dask=cluster.scheduler_address, progress=False,
                           log=lambda line: None)
    assert remote.executor.startswith("dask") and remote.fitted == local.fitted == 1
    a = json.loads((tmp_path / "local" / "s1.json").read_text())
    b = json.loads((tmp_path / "dask" / "s1.json").read_text())
    assert without_times(a) == without_times(b)


def test_batch_fits_every_frame_of_a_bag(scans, tmp_path):
    pytest.importorskip("rosbags")
    from bags import ROS1, pc2_msg, write_bag

    pts = [np.load(p)["points"][::4] for p in scans]
    bag = write_bag(tmp_path / "drive.bag", {"/lidar": [pc2_msg(ROS1, x, ros1=True) for x in pts]}, "ros1")
    out = tmp_path / "out"
    assert main(["batch", "--bag", str(bag), "--topic", "/lidar", "--method", "em", "--family", "gaussian",
                 "--workers", "1", "--out", str(out)]) == 0
    rows = _rows(out)
    assert [r["name"] for r in rows] == ["drive-00000", "drive-00001"]
    for i, r in enumerate(rows):
        res = json.loads((out / f"{r['name']}.json").read_text())
        assert res["diagnostics"]["batch"]["index"] == i and res["diagnostics"]["batch"]["topic"] == "/lidar"
        assert r["status"] == "fitted" and int(r["k"]) >= 1


@pytest.mark.parametrize("args, says", [
    (["--topic", "/x"], "--topic chooses the topic of --bag"),
    ([], "nothing to fit"),
    (["{bag}"], "give it as --bag BAG"),
    (["{scan}", "--workers", "2", "--dask", "tcp://127.0.0.1:1"], "--workers is for local processes"),
])
def test_batch_argument_errors_are_one_line_with_status_2(scans, tmp_path, capsys, args, says):
    bag = tmp_path / "x.bag"
    bag.write_bytes(b"")
    args = [a.format(bag=bag, scan=scans[0]) for a in args]
    assert main(["batch", *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err
    assert not (tmp_path / "out" / "summary.csv").exists()


def test_a_pool_starts_the_largest_scans_first_and_gives_each_worker_twice_its_share_of_cores(tmp_path):
    from bayesdock.batch import Frame, largest_first, worker_threads

    sizes = {"a": 10, "b": 300, "c": 10, "d": 50}
    frames = []
    for name, n in sizes.items():
        (tmp_path / name).write_bytes(b"x" * n)
        frames.append(Frame(str(tmp_path / name), name=name))
    bag = [Frame(str(tmp_path / "a"), "/t", i, f"bag-{i}") for i in range(2)]
    missing = Frame(str(tmp_path / "gone"), name="gone")
    order = [f.name for f in largest_first(frames + bag + [missing])]
    # by size, equal sizes (and a bag's frames, and a file that is gone) in their given order
    assert order == ["b", "d", "a", "c", "bag-0", "bag-1", "gone"]
    assert [worker_threads(c, w) for c, w in ((2, 2), (2, 1), (16, 4), (16, 16), (2, 4), (1, 1))] == [2, 2, 8, 2, 1, 1]
