"""Chains in threads (issue #10 item 1): a plain script samples, and the backend never changes the chains.

The chains run in threads of the calling process by default, in spawned processes on request
(``processes=N``), or one after another (``threads=1``); each comparison below is bit for bit,
over every array the posterior records.
"""

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from bayesdock.priors import PlanePriors
from samplers import chains as ch
from samplers import checkpoint as ckpt
from samplers.families import plane3d
from samplers.rjmcmc import em_starts, sample_patches, sample_planes

ROOT = Path(__file__).resolve().parents[2]
PRI = PlanePriors(k_max=4)
TRACES = ("k", "log_lik", "log_post", "hyp", "info", "par", "counts", "start_k")
MULTICORE = (os.cpu_count() or 1) >= 2


def _points(seed=3, n1=120, n2=60):
    """Two small walls and a little clutter (190 points with the defaults)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, n1)
    w1 = np.c_[t, 2.0 + rng.normal(0, 0.01, n1), rng.uniform(-0.3, 0.3, n1)]
    t = rng.uniform(-0.5, 0.5, n2)
    w2 = np.c_[1.5 + rng.normal(0, 0.01, n2), 1.2 + t, rng.uniform(-0.3, 0.3, n2)]
    return np.vstack([w1, w2, rng.uniform(-2, 2, (10, 3))])


X = _points()


def _same(p, q, names=TRACES):
    for name in names:
        a, b = np.asarray(getattr(p, name)), np.asarray(getattr(q, name))
        assert a.shape == b.shape, name
        assert np.array_equal(a, b, equal_nan=True), name


@pytest.fixture(scope="module")
def starts():
    return em_starts(X, PRI, None, seed=5)


# ----------------------------------------------------------------------------- a script, as users write one

SCRIPT = """\
import hashlib
import numpy as np
from bayesdock.model import PlaneMixtureModel, SamplerSettings
from bayesdock.priors import PlanePriors
from samplers.chains import chain_workers

rng = np.random.default_rng(3)
t = rng.uniform(-1, 1, 120)
w1 = np.c_[t, 2.0 + rng.normal(0, 0.01, 120), rng.uniform(-0.3, 0.3, 120)]
t = rng.uniform(-0.5, 0.5, 60)
w2 = np.c_[1.5 + rng.normal(0, 0.01, 60), 1.2 + t, rng.uniform(-0.3, 0.3, 60)]
X = np.vstack([w1, w2, rng.uniform(-2, 2, (10, 3))])
model = PlaneMixtureModel(priors=PlanePriors(k_max=4), sampler=SamplerSettings(chains=2, sweeps=80{extra}))
post = model.sample(X, seed=11, progress=False)
digest = hashlib.sha256(post.log_post.tobytes() + post.k.tobytes()).hexdigest()[:16]
print("BACKEND", *chain_workers(2{workers}))
print("SAMPLED", post.chains, post.sweeps, digest)
"""


def _script(tmp_path, extra="", workers=""):
    p = tmp_path / "analyse.py"
    p.write_text(SCRIPT.format(extra=extra, workers=workers))
    return p


def _python(args, cwd, stdin=None, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, stdin=stdin, capture_output=True, text=True,
                          timeout=timeout)


def _in_process_digest():
    """What the script prints as SAMPLED, computed here with the chains one after another."""
    from bayesdock.model import PlaneMixtureModel, SamplerSettings

    post = PlaneMixtureModel(priors=PRI, sampler=SamplerSettings(chains=2, sweeps=80, threads=1)).sample(
        X, seed=11, progress=False)
    return f"SAMPLED 2 80 {hashlib.sha256(post.log_post.tobytes() + post.k.tobytes()).hexdigest()[:16]}"


@pytest.fixture(scope="module")
def expected_line():
    return _in_process_digest()


def test_a_script_without_main_guard_samples(tmp_path, expected_line):
    r = _python([str(_script(tmp_path))], tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    if MULTICORE:
        assert "BACKEND threads 2" in lines, r.stdout
    assert expected_line in lines, (r.stdout, expected_line)  # the serial in-process run's chains


def test_a_script_on_stdin_samples(tmp_path, expected_line):
    with open(_script(tmp_path)) as f:
        r = _python(["-"], tmp_path, stdin=f)
    assert r.returncode == 0, r.stderr
    assert expected_line in r.stdout.splitlines(), (r.stdout, expected_line)


def test_processes_from_stdin_say_why_they_cannot_start(tmp_path):
    with open(_script(tmp_path, extra=", processes=2", workers=", processes=2")) as f:
        r = _python(["-"], tmp_path, stdin=f)
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError: cannot run the chains in worker processes") and "<stdin>" in last, r.stderr
    assert "threads" in last


def test_processes_without_main_guard_name_the_cause(tmp_path):
    """The negative control of the first test: the same script asking for processes still fails (as
    spawn must), and the error says why instead of only an exit code."""
    r = _python([str(_script(tmp_path, extra=", processes=2", workers=", processes=2"))], tmp_path)
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert "the worker process of chain" in last and "before it started" in last, r.stderr
    assert 'if __name__ == "__main__":' in last and "threads" in last
    assert "bootstrapping phase" in r.stderr  # the child's own traceback, printed above it


# ----------------------------------------------------------------------------- one result, whatever the backend


def test_plane_chains_identical_across_threads_processes_serial(starts, monkeypatch):
    real = plane3d.make_model

    def arrays(model):
        return [a for tup in model.kernel_inputs() for a in tup if isinstance(a, np.ndarray)]

    def spy(*a, **kw):
        models.append(real(*a, **kw))
        snapshots.append([v.copy() for v in arrays(models[-1])])
        return models[-1]

    models, snapshots = [], []
    monkeypatch.setattr(plane3d, "make_model", spy)
    kw = dict(chains=3, sweeps=300, seed=5, init=starts, progress=False, checkpoint_every=70)
    ref = sample_planes(X, PRI, threads=1, **kw)
    for backend in (dict(threads=2), dict(threads=3), dict(processes=2), dict(processes=1)):
        _same(ref, sample_planes(X, PRI, **backend, **kw))
    # the chains shared the model in threads (runs 1 and 2): nothing of it changed
    for i in (1, 2):
        assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(arrays(models[i]), snapshots[i]))
    # the comparisons can fail: another seed gives other chains
    assert not np.array_equal(ref.log_post, sample_planes(X, PRI, threads=2, **{**kw, "seed": 6}).log_post)


def test_parallel_allocation_kernels_from_two_threads():
    """Above 2048 points the plane sweep's allocation pass is a Numba parallel kernel; two chains
    launch it at once from their threads (the threading layer must allow it) and still give the
    serial run's chains."""
    Y = _points(seed=4, n1=1800, n2=700)
    assert plane3d.make_model(Y, PRI).n > 2048
    fits = em_starts(Y, PRI, None, seed=2)
    kw = dict(chains=2, sweeps=40, seed=9, init=fits, progress=False)
    backend, n = ch.chain_workers(2, threads=2)
    assert (backend, n) == ("threads", 2) or not ch.layer_is_thread_safe()[0]
    _same(sample_planes(Y, PRI, threads=1, **kw), sample_planes(Y, PRI, threads=2, **kw))


def test_patch_chains_identical_across_backends():
    from bayesdock.scan import Scan, preprocess
    from bayesdock.sensor import Sensor
    from samplers.families.patch.select import make_problem, select_k
    from sim import simulate

    pre = preprocess(Scan(simulate("box-wall", seed=0).points), lattice_aware=True)
    Y = pre.points[::3]
    prob = make_problem(Y, Sensor.from_dict(pre.diagnostics["sensor"]))
    sel = select_k(prob, range(1, 3), n_init=1)
    kw = dict(sensor=prob.sensor, chains=2, sweeps=40, burn=10, seed=5, init=sel, progress=False)
    ref = sample_patches(Y, threads=1, **kw)
    names = ("k", "log_lik", "log_post", "par", "rows", "globs", "counts")
    _same(ref, sample_patches(Y, threads=2, **kw), names)
    _same(ref, sample_patches(Y, processes=2, **kw), names)


def test_resume_in_threads_equals_uninterrupted(tmp_path, starts):
    kw = dict(chains=2, seed=5, init=starts, progress=False, burn=60)
    ref = sample_planes(X, PRI, sweeps=300, threads=1, **kw)
    f = tmp_path / "ck.npz"
    part = sample_planes(X, PRI, sweeps=110, checkpoint=f, checkpoint_every=25, threads=2, **kw)
    assert part.sweeps == 110
    assert [r.done for r in ckpt.load(f, plane3d.PlaneState)[1]] == [110, 110]
    _same(ref, sample_planes(X, PRI, sweeps=300, checkpoint=f, checkpoint_every=40, resume=True, threads=2, **kw))


# ----------------------------------------------------------------------------- run_chains itself


def _failing_worker(rng, chain, task, report):
    report(1)
    if chain == task:
        raise ValueError(f"chain {chain} fails on purpose")
    return chain


def test_an_exception_in_a_chain_thread_reaches_the_caller():
    with pytest.raises(ValueError, match="chain 1 fails on purpose") as e:
        ch.run_chains(_failing_worker, 1, seed=0, chains=3, threads=2, progress=False)
    assert any("chain 1" in n for n in getattr(e.value, "__notes__", []))
    assert ch.run_chains(_failing_worker, -1, seed=0, chains=3, threads=2, progress=False) == [0, 1, 2]


def test_backend_choice():
    assert ch.chain_workers(4, processes=1) == ("serial", 1)
    assert ch.chain_workers(4, processes=3) == ("processes", 3)
    assert ch.chain_workers(2, processes=8) == ("processes", 2)
    assert ch.chain_workers(4, threads=1) == ("serial", 1)
    assert ch.chain_workers(1) == ("serial", 1)
    if ch.layer_is_thread_safe()[0]:
        assert ch.chain_workers(3, threads=2) == ("threads", 2)
        assert ch.chain_workers(2) == (("threads", 2) if MULTICORE else ("serial", 1))
    with pytest.raises(ValueError, match="not both"):
        ch.chain_workers(2, threads=2, processes=2)


def test_a_layer_without_thread_safety_runs_the_chains_one_after_another(tmp_path):
    """Numba's workqueue layer aborts the process when two threads launch parallel kernels at once."""
    code = textwrap.dedent("""
        import warnings
        from samplers.chains import chain_workers, layer_is_thread_safe
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            print(layer_is_thread_safe(), chain_workers(2, threads=2), [str(x.message) for x in w])
    """)
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "(False, 'workqueue') ('serial', 1)" in r.stdout and "pip install tbb" in r.stdout, r.stdout


def test_the_chains_hot_loops_release_the_gil():
    """The compiled loops a chain spends its time in are nogil (what lets threads run them in parallel)."""
    from samplers.families.normal1d.sweep import run_sweeps
    from samplers.families.patch.sweep import run_block
    from samplers.families.plane3d.kernel import run_kernel

    for kernel in (run_kernel, run_block, run_sweeps):
        assert kernel.targetoptions.get("nogil") is True, kernel


def _slow_worker(rng, chain, task, report):
    """A chain whose 'blocks' take ``task`` seconds: one message, then the block, then its report."""
    report.send("started")
    time.sleep(task)
    report(1)
    return chain


def _interrupt_on(times):
    def on_message(chain, msg):
        if chain == 0:
            for _ in range(times):
                signal.raise_signal(signal.SIGINT)
    return on_message


def test_threads_first_ctrl_c_stops_at_the_next_report_second_at_once():
    t0 = time.perf_counter()
    with pytest.raises(ch.ChainsInterrupted) as e:  # the first: each chain stops at its block's end
        ch.run_chains(_slow_worker, 0.5, seed=0, chains=4, threads=2, progress=False, on_message=_interrupt_on(1))
    assert e.value.results[2:] == [None, None]  # chains 2 and 3 never started
    assert 0.4 < time.perf_counter() - t0 < 5
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt) as e:  # the second: at once, the blocks still running
        ch.run_chains(_slow_worker, 3.0, seed=0, chains=2, threads=2, progress=False, on_message=_interrupt_on(2))
    assert not isinstance(e.value, ch.ChainsInterrupted) and time.perf_counter() - t0 < 2.5
