"""Checkpoint files of RJMCMC runs: save, load, check against a run's settings.

One file per run, an ``.npz`` archive written atomically (a temporary file
in the same folder, then ``os.replace``), read with ``allow_pickle=False``:

* ``meta`` - a 0-d unicode array holding JSON: ``format``
  (:data:`FORMAT`), ``settings`` (seed, chains, sweeps, burn, thin, priors,
  ``prior_only``, the number of points and SHA-256 digests of the points
  and of the whole model), and per chain ``done`` (sweeps finished),
  ``start_k``, ``seconds``, ``rng`` (the chain's
  ``numpy.random.Generator.bit_generator.state`` after sweep ``done``, or at
  its start when ``done`` is 0), and the names of its arrays and the
  sampler state's scalar fields;
* ``c{i}.out.{name}`` - chain i's outputs so far (per-sweep traces
  ``k``, ``log_lik`` ..., of length ``done``; the kept draws ``par``; the
  move ``counts``, summed);
* ``c{i}.state.{field}`` - the array fields of chain i's sampler state
  after sweep ``done`` (whatever fields the state dataclass has).

A chain continued from its ``rng`` and ``state`` draws exactly what it
would have drawn had it never stopped, so a resumed run equals an
uninterrupted one bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.files import atomic_write

__all__ = ["FORMAT", "ChainRecord", "save", "load", "precheck", "data_digest", "model_digest", "seed_key",
           "n_draws", "draw_index", "check_settings"]

FORMAT = "bayesdock.checkpoint/1"

#: outputs summed over blocks (all others are concatenated along their first axis)
SUM_KEYS = ("counts",)
#: outputs with one row per kept draw (all other concatenated ones have one row per sweep)
DRAW_KEYS = ("par", "rows", "glob")


def n_draws(done: int, burn: int, thin: int) -> int:
    """Number of kept draws among sweeps ``0 .. done - 1``."""
    return max(0, -(-(int(done) - int(burn)) // int(thin))) if done > burn else 0


def draw_index(done: int, burn: int, thin: int) -> np.ndarray:
    """Sweep index of each kept draw among sweeps ``0 .. done - 1``."""
    return int(burn) + int(thin) * np.arange(n_draws(done, burn, thin))


def _sha(h, a) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def data_digest(points) -> str:
    """SHA-256 of the points as float64."""
    h = hashlib.sha256()
    _sha(h, np.asarray(points, dtype=np.float64))
    return h.hexdigest()


def model_digest(model) -> str:
    """SHA-256 over every field of a model dataclass (arrays by value, others by JSON or repr)."""
    h = hashlib.sha256()
    for f in dataclasses.fields(model):
        v = getattr(model, f.name)
        h.update(f.name.encode())
        if isinstance(v, np.ndarray):
            _sha(h, v)
        elif dataclasses.is_dataclass(v):
            h.update(json.dumps(dataclasses.asdict(v), sort_keys=True, default=repr).encode())
        else:
            h.update(repr(v).encode())
    return h.hexdigest()


def seed_key(seed):
    """A JSON value that identifies a seed (None stays None)."""
    if seed is None:
        return None
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return int(seed)
    if isinstance(seed, np.random.SeedSequence):
        ent = seed.entropy
        return {"entropy": ent if isinstance(ent, int) else [int(x) for x in np.atleast_1d(ent)],
                "spawn_key": [int(x) for x in seed.spawn_key], "pool_size": int(seed.pool_size)}
    if isinstance(seed, np.random.Generator):
        return {"bit_generator_state": seed.bit_generator.state}
    return repr(seed)


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


class ChainRecord:
    """What is kept of one chain: outputs block by block, and where it stands.

    Attributes
    ----------
    done : int
        Sweeps finished.
    start_k : int
    seconds : float
        Time in the sampler so far.
    rng : dict or None
        ``bit_generator.state`` after sweep ``done``.
    state : dataclass instance or None
        The sampler state after sweep ``done`` (None when ``done`` is 0).
    """

    def __init__(self, done=0, start_k=-1, seconds=0.0, rng=None, state=None, outputs=None):
        self.done, self.start_k, self.seconds = int(done), int(start_k), float(seconds)
        self.rng, self.state = rng, state
        self._out: dict[str, list[np.ndarray]] = {k: [v] for k, v in (outputs or {}).items()}

    def add_block(self, msg: dict) -> None:
        """Append one block (``done``, ``start_k``, ``seconds``, ``rng``, ``state``, ``block``).

        The record changes in one step at the end, so an exception half-way
        leaves it as it was.
        """
        new = {k: list(v) for k, v in self._out.items()}
        for k, v in msg["block"].items():
            new.setdefault(k, []).append(np.asarray(v))
        self._out = new
        self.done, self.start_k = int(msg["done"]), int(msg["start_k"])
        self.seconds += float(msg["seconds"])
        self.rng, self.state = msg["rng"], msg["state"]

    def outputs(self) -> dict[str, np.ndarray]:
        """Outputs so far: per-sweep and per-draw arrays joined, ``counts`` summed."""
        res = {}
        for k, parts in self._out.items():
            if k in SUM_KEYS:
                v = parts[0].copy() if len(parts) == 1 else np.sum(np.stack(parts), axis=0)
            else:
                v = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=0)
            self._out[k] = [v]
            res[k] = v
        return res

    def rebase_draws(self, old_burn, old_thin, new_burn, new_thin) -> bool:
        """Keep the draws a run with ``new_burn, new_thin`` keeps; False if some are missing."""
        out = self.outputs()
        have = draw_index(self.done, old_burn, old_thin)
        want = draw_index(self.done, new_burn, new_thin)
        if np.array_equal(have, want):
            return True
        pos = np.searchsorted(have, want)
        if want.size and (pos.max() >= have.size or not np.array_equal(have[pos], want)):
            return False
        for k in DRAW_KEYS:
            if k in out:
                self._out[k] = [out[k][pos]]
        return True

    def result(self, upto: int | None = None, burn: int = 0, thin: int = 1) -> dict:
        """The chain as :func:`plane3d.run_chain` returns it, plus ``seconds`` and ``start_k``.

        ``upto``: only the first ``upto`` sweeps (the counts stay those of every sweep).
        """
        out = dict(self.outputs())
        if upto is not None:
            for k in out:
                if k in DRAW_KEYS:
                    out[k] = out[k][:n_draws(upto, burn, thin)]
                elif k not in SUM_KEYS:
                    out[k] = out[k][:upto]
        out["seconds"] = self.seconds
        out["start_k"] = self.start_k
        return out


def _one_line(e) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def save(path, settings: dict, records: list[ChainRecord], *, info: dict | None = None) -> Path:
    """Write a checkpoint atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    chains = []
    for i, r in enumerate(records):
        ch = {"done": r.done, "start_k": r.start_k, "seconds": r.seconds, "rng": r.rng,
              "outputs": [], "state": None}
        for k, v in r.outputs().items():
            arrays[f"c{i}.out.{k}"] = v
            ch["outputs"].append(k)
        if r.state is not None:
            st = {"class": type(r.state).__name__, "arrays": [], "scalars": {}}
            for f in dataclasses.fields(r.state):
                v = getattr(r.state, f.name)
                if isinstance(v, np.ndarray):
                    arrays[f"c{i}.state.{f.name}"] = v
                    st["arrays"].append(f.name)
                else:
                    st["scalars"][f.name] = _jsonable(v)
            ch["state"] = st
        chains.append(ch)
    meta = {"format": FORMAT, "settings": settings, "chains": chains, **(info or {})}
    arrays["meta"] = np.array(json.dumps(meta))
    with atomic_write(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def load(path, state_cls) -> tuple[dict, list[ChainRecord]]:
    """Read a checkpoint; ``InputError`` (naming the file) if it is missing, damaged or not one.

    Returns
    -------
    settings : dict
    records : list of ChainRecord
        ``state`` rebuilt as ``state_cls(**fields)``.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError("is a directory, expected a checkpoint file", path)
    if not path.exists():
        raise InputError("no such checkpoint file (leave out --resume to start a new run)", path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
            if head != b"PK\x03\x04":
                raise InputError("not a checkpoint (not an .npz archive)" if head else
                                 "not a checkpoint (empty file)", path)
            fh.seek(0)
            z = np.load(fh, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):  # pragma: no cover - the magic says zip
                raise InputError("not a checkpoint (expected an .npz archive)", path)
            with z:
                arrays = {k: z[k] for k in z.files}  # reads every member: the zip CRCs are checked
        if "meta" not in arrays:
            raise InputError("not a bayesdock checkpoint (an .npz archive without its 'meta' entry)", path)
        meta = json.loads(str(arrays.pop("meta")[()]))
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - numpy and zipfile raise many kinds on damaged bytes
        raise InputError(f"not a readable checkpoint, damaged or truncated ({_one_line(e)})", path) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise InputError(f"not a {FORMAT} file (format {fmt!r})", path)
    try:
        settings = meta["settings"]
        burn, thin = int(settings["burn"]), int(settings["thin"])
        records = []
        names = {f.name for f in dataclasses.fields(state_cls)}
        for i, ch in enumerate(meta["chains"]):
            done = int(ch["done"])
            outs = {k: arrays[f"c{i}.out.{k}"] for k in ch["outputs"]}
            for k, v in outs.items():
                want = n_draws(done, burn, thin) if k in DRAW_KEYS else None if k in SUM_KEYS else done
                if want is not None and (v.ndim == 0 or v.shape[0] != want):
                    raise ValueError(f"chain {i}: {k} has {v.shape[0] if v.ndim else 0} rows, expected {want}")
            state = None
            if ch["state"] is not None:
                st = ch["state"]
                got = set(st["arrays"]) | set(st["scalars"])
                if st["class"] != state_cls.__name__ or got != names:
                    raise InputError(f"written by another sampler version (state fields {sorted(got)}, "
                                     f"this version has {sorted(names)})", path)
                kw = {k: arrays[f"c{i}.state.{k}"] for k in st["arrays"]}
                kw.update(st["scalars"])
                state = state_cls(**kw)
            elif done > 0:
                raise ValueError(f"chain {i}: {done} sweeps done but no sampler state")
            if done > 0 and not isinstance(ch["rng"], dict):
                raise ValueError(f"chain {i}: no generator state")
            if ch["rng"] is not None:
                np.random.default_rng().bit_generator.state = ch["rng"]  # raises if it is not one
            records.append(ChainRecord(done, ch["start_k"], ch["seconds"], ch["rng"], state, outs))
        if len(records) != int(settings["chains"]):
            raise ValueError(f"{len(records)} chains stored, settings say {settings['chains']}")
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever is wrong with the contents
        raise InputError(f"damaged checkpoint (inconsistent contents: {_one_line(e)})", path) from None
    return settings, records


def precheck(path, resume: bool, state_cls=None) -> None:
    """Cheap checks before a run (``InputError`` naming the file).

    A new run's file must not exist yet and its folder must; a resumed run's
    file must be a readable checkpoint (of ``state_cls``, default the plane sampler's state).
    """
    path = Path(path)
    if resume:
        if state_cls is None:
            from samplers.families.plane3d import PlaneState as state_cls

        load(path, state_cls)
        return
    if path.is_dir():
        raise InputError("is a directory, expected a checkpoint file to write", path)
    if path.exists():
        raise InputError("checkpoint exists; resume it (--resume) or remove it to start again", path)
    if not path.parent.is_dir():
        raise InputError(f"folder {path.parent} does not exist", path)


def check_settings(path, saved: dict, now: dict) -> None:
    """Refuse (``InputError`` naming the file) a resume whose data or settings differ.

    ``sweeps`` may grow (the run is extended); ``burn`` and ``thin`` may
    change only as far as the kept draws allow (checked per chain by
    :meth:`ChainRecord.rebase_draws`).
    """
    def refuse(msg):
        raise InputError(f"checkpoint does not match this run: {msg}", path)

    if saved.get("sampler") != now["sampler"]:
        refuse(f"it is for sampler {saved.get('sampler')!r}, not {now['sampler']!r}")
    if saved.get("data_sha256") != now["data_sha256"]:
        refuse(f"other data ({saved.get('n_points')} points, this scan has {now['n_points']}, "
               "or the same number with other values)")
    if saved.get("thickness") != now.get("thickness"):
        refuse(f"thickness is {saved.get('thickness')!r} in the checkpoint, {now.get('thickness')!r} now")
    if saved.get("prior_only") != now["prior_only"]:
        refuse(f"prior_only is {saved.get('prior_only')} in the checkpoint, {now['prior_only']} now")
    sp, np_ = saved.get("priors") or {}, now["priors"]
    diff = sorted(k for k in set(sp) | set(np_) if sp.get(k) != np_.get(k))
    if diff:
        refuse("other priors (" + ", ".join(f"{k} {sp.get(k)} in the checkpoint, {np_.get(k)} now" for k in diff)
               + ")")
    if saved.get("seed") != now["seed"]:
        refuse(f"another seed (the sampler's seed is {saved.get('seed')} in the checkpoint, {now['seed']} now)")
    if saved.get("chains") != now["chains"]:
        refuse(f"{saved.get('chains')} chains in the checkpoint, {now['chains']} now")
    if saved.get("model_sha256") != now["model_sha256"]:
        refuse("other model constants (prior box, junk component, EM fits or proposal tuning)")
