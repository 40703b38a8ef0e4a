"""RJMCMC checkpoints: blocks, resume and Ctrl-C give exactly the chain of one uninterrupted run.

Each exactness test compares every recorded array bit for bit (k, log
likelihood, log posterior, hyperparameters, move records, kept draws, move
counts; through the CLI: the result file and the final checkpoint, which
also holds each chain's final state and generator state).
"""

import io
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import without_times

from bayesdock.cli import main
from bayesdock.errors import InputError
from bayesdock.priors import PlanePriors
from samplers import checkpoint as ckpt
from samplers import rjmcmc
from samplers.families import plane3d
from samplers.rjmcmc import SamplingInterrupted, em_starts, sample_planes

ROOT = Path(__file__).resolve().parents[2]
PRI = PlanePriors(k_max=4)
TRACES = ("k", "log_lik", "log_post", "hyp", "info", "par", "counts")


def _points(seed=3):
    """Two small walls and a little clutter: 190 points."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, 120)
    w1 = np.c_[t, 2.0 + rng.normal(0, 0.01, 120), rng.uniform(-0.3, 0.3, 120)]
    t = rng.uniform(-0.5, 0.5, 60)
    w2 = np.c_[1.5 + rng.normal(0, 0.01, 60), 1.2 + t, rng.uniform(-0.3, 0.3, 60)]
    return np.vstack([w1, w2, rng.uniform(-2, 2, (10, 3))])


X = _points()


@pytest.fixture(scope="module")
def starts():
    return em_starts(X, PRI, None, seed=5)


def _run(**kw):
    args = dict(chains=2, sweeps=300, seed=5, processes=1, progress=False)
    args.update(kw)
    return sample_planes(X, PRI, **args)


def _same(p, q):
    for name in TRACES:
        a, b = getattr(p, name), getattr(q, name)
        assert a.shape == b.shape, name
        assert np.array_equal(a, b, equal_nan=True), name
    assert p.burn == q.burn and p.thin == q.thin
    assert np.array_equal(p.start_k, q.start_k)


# ----------------------------------------------------------------------------- (a) blocks


def test_blocks_do_not_change_the_chain(starts, monkeypatch):
    models = []
    real = plane3d.make_model

    def spy(*a, **kw):
        models.append(real(*a, **kw))
        return models[-1]

    monkeypatch.setattr(plane3d, "make_model", spy)
    ref = _run(init=starts)
    monkeypatch.undo()
    # one compiled call for the whole chain, by hand, on the model sample_planes built
    (model,) = models
    for c in range(2):
        g = np.random.default_rng(5).spawn(2)[c]
        st = plane3d.state_from_em(g, model, starts[c % len(starts)])
        out = plane3d.run_chain(g, model, st, 300, burn=75, thin=1, block=10**9)
        for name in TRACES:
            assert np.array_equal(out[name], getattr(ref, name)[c], equal_nan=True), (c, name)
    for every in (1, 7, 64, 10**6):
        _same(ref, _run(init=starts, checkpoint_every=every))
    # thinned draws land on the same sweeps whatever the blocks
    t1 = _run(init=starts, thin=3, burn=10, checkpoint_every=5)
    t2 = _run(init=starts, thin=3, burn=10, checkpoint_every=10**6)
    _same(t1, t2)
    assert t1.par.shape[1] == len(range(10, 300, 3))
    # burn and thin only choose which sweeps' parameters are kept: the chain is the same
    assert np.array_equal(t1.k, ref.k) and np.array_equal(t1.log_post, ref.log_post)
    idx = np.arange(10, 300, 3)
    assert np.array_equal(t1.par[:, idx >= 75], ref.par[:, idx[idx >= 75] - 75], equal_nan=True)
    # a different seed does give a different chain (the comparisons above can fail)
    assert not np.array_equal(ref.log_post, _run(init=starts, seed=6).log_post)


# ----------------------------------------------------------------------------- (b) resume


@pytest.mark.parametrize("stop", [1, 40, 150, 299])
def test_resume_equals_uninterrupted(tmp_path, starts, stop):
    ref = _run(init=starts, burn=60, checkpoint_every=25)
    f = tmp_path / "ck.npz"
    part = _run(init=starts, sweeps=stop, burn=min(60, stop - 1), checkpoint=f, checkpoint_every=25)
    assert f.exists() and part.sweeps == stop
    settings, recs = ckpt.load(f, plane3d.PlaneState)
    assert [r.done for r in recs] == [stop, stop]
    # a fresh call, other block size, resumes to the full count
    res = _run(init=starts, burn=60, checkpoint=f, checkpoint_every=40, resume=True)
    _same(ref, res)
    # the final checkpoint holds the whole run and each chain's final state
    _, recs = ckpt.load(f, plane3d.PlaneState)
    assert [r.done for r in recs] == [300, 300]
    assert np.array_equal(recs[1].outputs()["k"], ref.k[1])
    assert recs[1].state.k == ref.k[1, -1]


def test_resume_extends_a_finished_run_and_default_burn(tmp_path, starts):
    """Resuming with more sweeps extends the run; the default burn (sweeps // 4) moves with it."""
    ref = _run(init=starts, sweeps=400)
    f = tmp_path / "ck.npz"
    short = _run(init=starts, sweeps=100, checkpoint=f)
    assert short.burn == 25
    longer = _run(init=starts, sweeps=400, checkpoint=f, resume=True)
    assert longer.burn == 100
    _same(ref, longer)
    # resuming the finished run again samples nothing and gives the same
    again = _run(init=starts, sweeps=400, checkpoint=f, resume=True)
    _same(ref, again)


def test_resume_refuses_mismatches(tmp_path, starts):
    f = tmp_path / "ck.npz"
    _run(init=starts, sweeps=100, burn=20, thin=2, checkpoint=f, checkpoint_every=30)
    before = f.read_bytes()
    cases = [
        (dict(seed=6), "seed"),
        (dict(chains=3), "chains"),
        (dict(sweeps=50), "more than"),
        (dict(burn=10, thin=2), "draws"),   # draws before sweep 20 were never kept
        (dict(burn=20, thin=3), "draws"),
    ]
    for kw, phrase in cases:
        args = dict(init=starts, sweeps=200, burn=20, thin=2, checkpoint=f, resume=True)
        args.update(kw)
        with pytest.raises(InputError) as e:
            _run(**args)
        msg = str(e.value)
        assert str(f) in msg and phrase in msg and "\n" not in msg, msg
    with pytest.raises(InputError, match="other data"):
        sample_planes(X + 1e-9, PRI, chains=2, sweeps=200, burn=20, thin=2, seed=5, processes=1,
                      progress=False, init=starts, checkpoint=f, resume=True)
    with pytest.raises(InputError, match="other priors.*k_max"):
        sample_planes(X, PlanePriors(k_max=5), chains=2, sweeps=200, burn=20, thin=2, seed=5, processes=1,
                      progress=False, init=starts, checkpoint=f, resume=True)
    with pytest.raises(InputError, match="exists"):
        _run(init=starts, sweeps=100, checkpoint=f)
    with pytest.raises(InputError, match="needs a checkpoint"):
        _run(init=starts, resume=True)
    assert f.read_bytes() == before  # a refused resume leaves the file alone
    # burn 40 with thin 2 is covered by the kept draws (sweeps 20, 22, ...): allowed
    ok = _run(init=starts, sweeps=200, burn=40, thin=2, checkpoint=f, resume=True)
    _same(_run(init=starts, sweeps=200, burn=40, thin=2), ok)


# ----------------------------------------------------------------------------- Ctrl-C in process


@pytest.mark.parametrize("backend", [dict(processes=1), dict(processes=2), dict(processes=None, threads=2)],
                         ids=["serial", "processes", "threads"])
def test_sigint_keeps_what_was_sampled(tmp_path, monkeypatch, starts, backend):
    ref = _run(init=starts, sweeps=3000)
    orig = rjmcmc._Checkpointer.on_message
    hit = []

    def on_message(self, chain, msg):
        orig(self, chain, msg)
        if chain == 0 and msg["done"] >= 200 and not hit:
            hit.append(1)
            signal.raise_signal(signal.SIGINT)  # Ctrl-C, once

    monkeypatch.setattr(rjmcmc._Checkpointer, "on_message", on_message)
    f = tmp_path / "ck.npz"
    with pytest.raises(SamplingInterrupted) as e:
        _run(init=starts, sweeps=3000, checkpoint=f, checkpoint_every=100, **backend)
    monkeypatch.undo()
    err = e.value
    assert isinstance(err, KeyboardInterrupt)
    assert 200 <= err.done[0] < 3000 and all(d % 100 == 0 for d in err.done)
    assert str(f) in str(err) and "resume" in str(err)
    _, recs = ckpt.load(f, plane3d.PlaneState)
    assert [r.done for r in recs] == err.done
    if err.posterior is not None:  # the part all chains reached is the reference's start
        m = err.posterior.sweeps
        assert np.array_equal(err.posterior.k, ref.k[:, :m])
        assert np.array_equal(err.posterior.log_post, ref.log_post[:, :m])
    _same(ref, _run(init=starts, sweeps=3000, checkpoint=f, resume=True))


def test_sigint_without_checkpoint_returns_the_samples(monkeypatch, starts):
    orig = rjmcmc._Checkpointer.on_message

    def on_message(self, chain, msg):
        orig(self, chain, msg)
        if chain == 1 and msg["done"] == 1000:
            signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(rjmcmc._Checkpointer, "on_message", on_message)
    with pytest.raises(SamplingInterrupted) as e:
        _run(init=starts, sweeps=3000, checkpoint_every=500)
    assert e.value.done == [3000, 1000] and e.value.checkpoint is None
    assert "not kept" in str(e.value)
    post = e.value.posterior
    assert post is not None and post.sweeps == 1000 and post.chains == 2
    monkeypatch.undo()
    ref = _run(init=starts, sweeps=3000)
    assert np.array_equal(post.k, ref.k[:, :1000])
    assert np.array_equal(post.par, ref.par[:, :1000 - ref.burn], equal_nan=True)


def test_progress_bar_starts_at_the_resumed_sweep(tmp_path, monkeypatch, starts):
    f = tmp_path / "ck.npz"
    _run(init=starts, sweeps=120, burn=10, checkpoint=f)
    seen = {}
    import samplers.chains as chains_mod

    real = chains_mod._progress_bar

    def spy(total, desc, enabled, initial=0):
        seen.update(total=total, initial=initial)
        return real(total, desc, enabled, initial)

    monkeypatch.setattr(chains_mod, "_progress_bar", spy)
    _run(init=starts, sweeps=300, burn=10, checkpoint=f, resume=True, progress=True)
    assert seen == {"total": 600, "initial": 240}


# ----------------------------------------------------------------------------- the file itself


def test_checkpoint_file_format(tmp_path, starts):
    f = tmp_path / "ck.npz"
    _run(init=starts, sweeps=60, burn=10, checkpoint=f, checkpoint_every=20)
    assert not [p for p in tmp_path.iterdir() if p.name != "ck.npz"]  # no temporary left
    with np.load(f, allow_pickle=False) as z:  # no pickles anywhere
        meta = json.loads(str(z["meta"][()]))
        names = set(z.files)
    assert meta["format"] == ckpt.FORMAT
    s = meta["settings"]
    assert (s["seed"], s["chains"], s["sweeps"], s["burn"], s["thin"]) == (5, 2, 60, 10, 1)
    assert s["priors"]["k_max"] == 4 and s["data_sha256"] == ckpt.data_digest(X)
    for i, ch in enumerate(meta["chains"]):
        assert ch["done"] == 60 and ch["rng"]["bit_generator"] == "PCG64"
        for fld in ("par", "z", "stats", "hyp"):
            assert f"c{i}.state.{fld}" in names
        assert "k" in ch["state"]["scalars"]
        for name in TRACES:
            assert f"c{i}.out.{name}" in names


def test_state_is_saved_generically(tmp_path):
    """Every dataclass field of the state is saved and restored, whatever the fields are."""
    from dataclasses import dataclass

    @dataclass
    class S:
        k: int
        par: np.ndarray
        extra: np.ndarray
        flag: float

    st = S(3, np.arange(6.0).reshape(2, 3), np.array([1, 2], dtype=np.int64), 0.5)
    rec = ckpt.ChainRecord(done=2, start_k=3, rng=np.random.default_rng(1).bit_generator.state, state=st,
                           outputs={"k": np.array([3, 3]), "counts": np.ones((2, 2), dtype=np.int64)})
    f = tmp_path / "s.npz"
    settings = {"burn": 0, "thin": 1, "chains": 1}
    ckpt.save(f, settings, [rec])
    _, (back,) = ckpt.load(f, S)
    assert back.state.k == 3 and back.state.flag == 0.5
    assert np.array_equal(back.state.par, st.par) and back.state.extra.dtype == np.int64
    with pytest.raises(InputError, match="another sampler version"):
        ckpt.load(f, plane3d.PlaneState)


# ----------------------------------------------------------------------------- the command line


def _scan(tmp_path, X=X, name="scan.npz"):
    p = tmp_path / name
    np.savez(p, points=X)
    return p


SWEEPS, EVERY = 20000, 2000  # a CLI run samples for a second or two: time to stop it half-way


def _fit_args(scan, out, *extra, chains=1, sweeps=SWEEPS, seed=1):
    return ["fit", str(scan), "--method", "rjmcmc", "--family", "gaussian", "--no-preprocess", "--priors",
            str(_priors(scan.parent)),
            "--chains", str(chains), "--sweeps", str(sweeps), "--seed", str(seed), "--out", str(out), *extra]


def _priors(folder):
    p = folder / "priors.toml"
    if not p.exists():
        p.write_text("k_max = 4\n")
    return p


def _strip(d):
    return without_times(d, drop=("timings", "scan"))


def _ck_arrays(path):
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"][()]))
        arrays = {k: z[k] for k in z.files if k != "meta"}
    chains = [{k: v for k, v in ch.items() if k != "seconds"} for ch in meta["chains"]]
    return meta["settings"], chains, arrays


def _same_checkpoints(a, b):
    sa, ca, aa = _ck_arrays(a)
    sb, cb, ab = _ck_arrays(b)
    assert sa == sb and ca == cb
    assert set(aa) == set(ab)
    for k in aa:
        assert np.array_equal(aa[k], ab[k], equal_nan=True), k


def _cli(argv, capsys):
    rc = main(argv)
    return rc, capsys.readouterr().err


def _start(argv, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "bayesdock.cli", *argv], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for(path, proc, timeout=120.0):
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"exited ({proc.returncode}) before a checkpoint: {proc.communicate()[1]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("no checkpoint appeared")
        time.sleep(0.005)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Uninterrupted CLI runs (in this process), with their final checkpoints."""
    d = tmp_path_factory.mktemp("ref")
    scan = _scan(d)
    refs = {}
    for chains in (1, 2):
        out, ck = d / f"r{chains}.json", d / f"ck{chains}.npz"
        assert main(_fit_args(scan, out, "--checkpoint", str(ck), "--checkpoint-every", str(EVERY),
                              chains=chains)) == 0
        refs[chains] = (json.loads(out.read_text()), ck)
    return refs


def test_cli_sigkill_then_resume(tmp_path, capsys, reference):
    scan = _scan(tmp_path)
    out, ck = tmp_path / "r.json", tmp_path / "ck.npz"
    argv = _fit_args(scan, out, "--checkpoint", str(ck), "--checkpoint-every", str(EVERY))
    proc = _start(argv, tmp_path)
    _wait_for(ck, proc)
    proc.kill()  # SIGKILL: nothing runs after it
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    _, recs = ckpt.load(ck, plane3d.PlaneState)
    assert 0 < recs[0].done < SWEEPS and recs[0].done % EVERY == 0  # killed mid-run
    rc, err = _cli(argv + ["--resume"], capsys)
    assert rc == 0, err
    ref, ref_ck = reference[1]
    assert _strip(json.loads(out.read_text())) == _strip(ref)
    _same_checkpoints(ck, ref_ck)


def test_cli_sigint_exit_130_then_resume(tmp_path, capsys, reference):
    scan = _scan(tmp_path)
    out, ck = tmp_path / "r.json", tmp_path / "ck.npz"
    argv = _fit_args(scan, out, "--checkpoint", str(ck), "--checkpoint-every", str(EVERY), chains=2)
    proc = _start(argv, tmp_path)
    _wait_for(ck, proc)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C at a terminal: to the command and its worker processes
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines[-1].startswith("bayesdock: interrupted: chains finished "), err
    assert str(ck) in lines[-1] and "--resume" in lines[-1]
    assert "Traceback" not in err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    _, recs = ckpt.load(ck, plane3d.PlaneState)
    done = [r.done for r in recs]
    assert f"finished {done[0]}, {done[1]} of {SWEEPS}" in lines[-1]
    assert all(d % EVERY == 0 for d in done) and min(done) < SWEEPS
    rc, err = _cli(argv + ["--resume"], capsys)
    assert rc == 0, err
    ref, ref_ck = reference[2]
    assert _strip(json.loads(out.read_text())) == _strip(ref)
    _same_checkpoints(ck, ref_ck)


def _one_line_exit_2(rc, err, path, phrase, out):
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert str(path) in lines[0] and phrase in lines[0], lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_cli_resume_mismatch_exit_2(tmp_path, capsys):
    scan = _scan(tmp_path)
    other = _scan(tmp_path, _points(seed=4), name="other.npz")
    out, ck = tmp_path / "r.json", tmp_path / "ck.npz"
    assert main(_fit_args(scan, tmp_path / "first.json", "--checkpoint", str(ck), sweeps=400)) == 0
    capsys.readouterr()
    res = ["--checkpoint", str(ck), "--resume"]
    none = tmp_path / "none.npz"
    cases = [
        (_fit_args(other, out, *res, sweeps=400), ck, "other data"),
        (_fit_args(scan, out, *res, sweeps=400, seed=2), ck, "seed"),
        (_fit_args(scan, out, *res, sweeps=400, chains=2), ck, "chains"),
        (_fit_args(scan, out, *res, sweeps=200), ck, "more than"),
        (_fit_args(scan, out, "--checkpoint", str(ck), sweeps=400), ck, "exists"),
        (_fit_args(scan, out, "--checkpoint", str(none), "--resume", sweeps=400), none, "no such checkpoint"),
    ]
    for argv, path, phrase in cases:
        rc, err = _cli(argv, capsys)
        _one_line_exit_2(rc, err, path, phrase, out)
    assert not none.exists()
    pri = tmp_path / "p5.toml"
    pri.write_text("k_max = 5\n")
    argv = _fit_args(scan, out, *res, sweeps=400)
    argv[argv.index("--priors") + 1] = str(pri)
    rc, err = _cli(argv, capsys)
    _one_line_exit_2(rc, err, ck, "other priors", out)
    em = _fit_args(scan, out, "--checkpoint", str(ck))
    em[em.index("rjmcmc")] = "em"
    for argv, phrase in [(_fit_args(scan, out, "--resume"), "need --checkpoint"), (em, "--method rjmcmc")]:
        rc, err = _cli(argv, capsys)
        assert rc == 2 and phrase in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()
    # the matching resume works (and extends the run)
    rc, err = _cli(_fit_args(scan, out, *res, sweeps=800), capsys)
    assert rc == 0, err


def _damaged(tmp_path, good):
    data = good.read_bytes()
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    no_meta = tmp_path / "nometa.npz"
    np.savez(no_meta, points=X)
    single = tmp_path / "single.npy"
    np.save(single, X)
    cases = {"truncated.npz": data[: len(data) // 2], "flipped.npz": bytes(flipped), "empty.npz": b"",
             "text.npz": b"not a checkpoint\n" * 10}
    paths = []
    for name, content in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        paths.append(p)
    def edit_meta(name, change):  # a well-formed archive whose meta is changed
        p = tmp_path / name
        with zipfile.ZipFile(good) as zin, zipfile.ZipFile(p, "w") as zout:
            for item in zin.infolist():
                body = zin.read(item)
                if item.filename == "meta.npy":
                    meta = json.loads(str(np.load(io.BytesIO(body))[()]))
                    change(meta)
                    buf = io.BytesIO()
                    np.save(buf, np.array(json.dumps(meta)))
                    body = buf.getvalue()
                zout.writestr(item, body)
        return p

    fmt = edit_meta("format.npz", lambda m: m.update(format="something/9"))
    done = edit_meta("done.npz", lambda m: m["chains"][0].update(done=m["chains"][0]["done"] - 1))
    nochain = edit_meta("nochain.npz", lambda m: m["chains"].pop())
    return paths + [no_meta, single, fmt, done, nochain]


def test_cli_damaged_checkpoint_exit_2(tmp_path, capsys):
    scan = _scan(tmp_path)
    good = tmp_path / "good.npz"
    assert main(_fit_args(scan, tmp_path / "g.json", "--checkpoint", str(good), sweeps=300)) == 0
    capsys.readouterr()
    out = tmp_path / "r.json"
    for bad in _damaged(tmp_path, good):
        rc, err = _cli(_fit_args(scan, out, "--checkpoint", str(bad), "--resume", sweeps=300), capsys)
        _one_line_exit_2(rc, err, bad, "", out)
        assert any(w in err for w in ("damaged", "not a", "truncated")), err


def test_api_damaged_checkpoint(tmp_path, starts):
    good = tmp_path / "good.npz"
    _run(init=starts, sweeps=50, checkpoint=good)
    for bad in _damaged(tmp_path, good):
        with pytest.raises(InputError) as e:
            _run(init=starts, sweeps=50, checkpoint=bad, resume=True)
        assert str(bad) in str(e.value) and "\n" not in str(e.value)


def test_random_damage_is_always_an_input_error(tmp_path, starts):
    """Bytes changed anywhere: the file loads as it was (bytes no check covers) or InputError."""
    good = tmp_path / "good.npz"
    _run(init=starts, sweeps=30, checkpoint=good)
    ref_settings, ref = ckpt.load(good, plane3d.PlaneState)
    data = good.read_bytes()
    rng = np.random.default_rng(0)
    bad = tmp_path / "bad.npz"
    refused = 0
    for t in range(150):
        b = bytearray(data)
        for pos in rng.integers(0, len(b), size=rng.integers(1, 4)):
            b[pos] = int(rng.integers(0, 256))
        if t % 5 == 0:
            b = b[: int(rng.integers(0, len(b)))]
        bad.write_bytes(bytes(b))
        try:
            settings, recs = ckpt.load(bad, plane3d.PlaneState)
        except InputError as e:
            assert str(bad) in str(e) and "\n" not in str(e)
            refused += 1
            continue
        assert settings == ref_settings
        for r, q in zip(recs, ref):
            assert r.done == q.done and r.rng == q.rng
            for k, v in q.outputs().items():
                assert np.array_equal(r.outputs()[k], v, equal_nan=True)
    assert refused > 100
