"""Checkpoints: safetensors for arrays, JSON for everything else; atomic; never pickled.

A model directory holds

    weights.safetensors   the acting (eval) networks: all that evaluation needs
    config.json           {"algo", "config", "env_spec"}
    meta.json             format, algo, scenario, seed, episodes, versions, git commit, sha256 of every file
and, for a checkpoint that can be resumed, any of
    target.safetensors    target networks
    optimizer.safetensors Adam moments (their scalars are in training.json)
    replay.safetensors    the replay buffer (and priorities); its wide per-transition fields (network inputs, stored
                          LSTM states, labels) in replay-000.safetensors, ... of CHUNK_ROWS rows each, so that a
                          checkpoint rewrites only the chunks that changed since the last one (the others are
                          hard links to the previous checkpoint's files)
    run.safetensors       env state, acting state, per-episode accumulators
    training.json         counters, schedules, RNG states, replay/optimizer/env metadata

A directory is written under a temporary name and swapped in with ``os.replace`` (the previous one
is kept as ``<name>.old`` until the swap is done, and is what :func:`resolve` falls back to if a
crash hit between the two renames). Loading reads JSON with ``json`` and arrays with
``safetensors`` only, and checks every file's sha256 first: a corrupted or missing file is a
ValueError, never a half-loaded agent.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "uavnav-agent/1"
"""Checkpoint format tag written to meta.json."""
WEIGHTS = "weights.safetensors"
REQUIRED = (WEIGHTS, "config.json", "meta.json")
"""Files every model directory has (all that ``load`` reads)."""

_GIT: dict[str, str | None] = {}


def git_commit() -> str | None:
    """The commit of the source tree uavnav is imported from (None outside a git checkout)."""
    if "commit" not in _GIT:
        here = Path(__file__).resolve().parent
        try:
            out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                                 timeout=5, check=False)
            _GIT["commit"] = out.stdout.strip() or None if out.returncode == 0 else None
            if _GIT["commit"]:
                dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                                       capture_output=True, text=True, timeout=5, check=False)
                if dirty.returncode == 0 and dirty.stdout.strip():
                    _GIT["commit"] += "-dirty"
        except (OSError, subprocess.SubprocessError):
            _GIT["commit"] = None
    return _GIT["commit"]


def versions() -> dict[str, str]:
    """Versions of what produced a checkpoint."""
    import torch

    try:
        from importlib.metadata import version

        uv = version("uavnav")
    except Exception:  # pragma: no cover - not installed
        uv = "unknown"
    return {"uavnav": uv, "torch": torch.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def sha256(path: Path) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_json(path: Path, obj: Any) -> None:
    """Write JSON (sorted keys, no NaN) and fsync."""
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())


def read_json(path: Path) -> Any:
    """Read JSON, with a ValueError naming the file if it is missing or not valid JSON."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise ValueError(f"checkpoint file {str(path)!r} is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"checkpoint file {str(path)!r} is corrupted (not valid JSON: {e})") from None


def write_arrays(path: Path, arrays: dict[str, Any]) -> None:
    """Write numpy arrays / torch tensors to a safetensors file (contiguous copies) and fsync.

    A failed write (a full disk, a read-only directory) is an OSError naming the file, whichever library raised.
    """
    from safetensors import SafetensorError
    from safetensors.numpy import save_file

    out = {}
    for k, v in arrays.items():
        if hasattr(v, "detach"):
            v = v.detach().cpu().numpy()
        out[k] = np.ascontiguousarray(v)
    try:
        save_file(out, str(path))
    except SafetensorError as e:          # its I/O errors are not OSErrors
        raise OSError(f"cannot write checkpoint file {str(path)!r}: {e}") from None
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Read a safetensors file into numpy arrays; ValueError if missing or corrupted."""
    from safetensors.numpy import load_file

    if not path.is_file():
        raise ValueError(f"checkpoint file {str(path)!r} is missing")
    try:
        return load_file(str(path))
    except Exception as e:  # safetensors raises its own error types for bad headers / sizes
        raise ValueError(f"checkpoint file {str(path)!r} is corrupted ({type(e).__name__}: {e})") from None


@contextmanager
def atomic_dir(path: str | Path):
    """Yield a fresh temporary directory that replaces ``path`` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    old = path.parent / f"{path.name}.old"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old.exists():
        shutil.rmtree(old)
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)
    _fsync_dir(path.parent)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def resolve(path: str | Path) -> Path:
    """The model directory of ``path``: itself, its ``model/`` (a run directory), or a surviving ``.old``."""
    p = Path(path)
    for cand in (p, p / "model"):
        if (cand / "meta.json").is_file():
            return cand
        old = cand.parent / f"{cand.name}.old"
        if not cand.exists() and (old / "meta.json").is_file():
            return old
    if not p.exists():
        raise ValueError(f"model directory {str(p)!r} does not exist")
    raise ValueError(f"{str(p)!r} is not a model directory (no meta.json in it or in {str(p / 'model')!r})")


CHUNK_ROWS = 4096
"""Transitions per replay chunk file (replay-NNN.safetensors)."""
REPLAY = "replay.safetensors"


def write_model_dir(path: str | Path, files: dict[str, Any], meta: dict[str, Any]) -> Path:
    """Write a model directory atomically. ``files``: name -> dict of arrays (.safetensors) or JSON object.

    ``replay.safetensors`` is written as its head and chunks (module docstring); a chunk whose content equals the
    same chunk of the directory being replaced is a hard link to that file instead of a new write.
    """
    path = Path(path)
    before = _previous_chunks(path)
    with atomic_dir(path) as tmp:
        hashes: dict[str, str] = {}
        chunks: list[dict[str, str]] = []
        for name, content in files.items():
            f = tmp / name
            if name == REPLAY:
                content, parts = split_replay(content)
                chunks = [_write_chunk(tmp, i, part, before, hashes) for i, part in enumerate(parts)]
            if name.endswith(".safetensors"):
                write_arrays(f, content)
            elif name.endswith(".json"):
                write_json(f, content)
            else:
                raise ValueError(f"unsupported checkpoint file {name!r}")
            hashes[name] = sha256(f)
        meta = dict(meta, format=FORMAT, files=hashes, saved_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        if chunks:
            meta["replay_chunks"] = chunks
        write_json(tmp / "meta.json", meta)
    return path


def split_replay(arrays: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], list[dict[str, np.ndarray]]]:
    """(head, chunks) of a replay's arrays: the wide fields (``replay.*`` with a row per transition and more than
    one number per row) cut into CHUNK_ROWS-row chunks; the rest (scalars per transition, priorities, staging) stay
    in the head. No chunks where the wide fields do not share their row count."""
    wide = {k: v for k, v in arrays.items() if k.startswith("replay.") and np.ndim(v) >= 2}
    rows = {len(v) for v in wide.values()}
    n = rows.pop() if len(rows) == 1 else 0
    if n == 0:
        return arrays, []
    head = {k: v for k, v in arrays.items() if k not in wide}
    return head, [{k: v[i:i + CHUNK_ROWS] for k, v in wide.items()} for i in range(0, n, CHUNK_ROWS)]


def _content_hash(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        v = np.ascontiguousarray(arrays[k])
        h.update(f"{k}:{v.dtype.str}:{v.shape};".encode())
        h.update(memoryview(v).cast("B"))
    return h.hexdigest()


def _previous_chunks(path: Path) -> dict[str, tuple[Path, str, str]]:
    """The replay chunks of the model directory at ``path`` (before it is replaced): file name -> (file, content
    hash, file sha256)."""
    try:
        meta = read_json(path / "meta.json")
    except ValueError:
        return {}
    files = meta.get("files", {}) if isinstance(meta, dict) else {}
    out = {}
    for c in meta.get("replay_chunks", []) if isinstance(meta, dict) else []:
        if c.get("file") in files:
            out[c["file"]] = (path / c["file"], c.get("content", ""), files[c["file"]])
    return out


def _write_chunk(tmp: Path, i: int, part: dict[str, np.ndarray], before: dict[str, tuple[Path, str, str]],
                 hashes: dict[str, str]) -> dict[str, str]:
    """Write replay chunk ``i`` into ``tmp`` (a hard link where the previous checkpoint's chunk ``i`` holds the same
    content); its entry of meta.json's ``replay_chunks``, its sha256 into ``hashes``."""
    name = f"replay-{i:03d}.safetensors"
    content = _content_hash(part)
    old = before.get(name)
    if old is not None and old[1] == content:
        try:
            os.link(old[0], tmp / name)
            hashes[name] = old[2]
            return {"file": name, "content": content}
        except OSError:          # no hard links here (or the file went away): write it
            pass
    write_arrays(tmp / name, part)
    hashes[name] = sha256(tmp / name)
    return {"file": name, "content": content}


def read_model_dir(path: str | Path, names: tuple[str, ...] | None = None) -> tuple[Path, dict, dict[str, Any]]:
    """(model dir, meta, {name: content}) for ``names`` (default: the required files), hashes checked."""
    d = resolve(path)
    meta = read_json(d / "meta.json")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{str(d)!r} is not a uavnav checkpoint (format {fmt!r}, expected {FORMAT!r})")
    hashes = meta.get("files", {})
    out: dict[str, Any] = {}
    for name in names or (WEIGHTS, "config.json"):
        if name not in hashes:
            raise ValueError(f"checkpoint {str(d)!r} has no {name!r}")
        f = _checked(d, name, hashes)
        out[name] = read_arrays(f) if name.endswith(".safetensors") else read_json(f)
    if REPLAY in out and meta.get("replay_chunks"):
        out[REPLAY] = _join_chunks(d, meta, hashes, out[REPLAY])
    return d, meta, out


def _checked(d: Path, name: str, hashes: dict[str, str]) -> Path:
    """File ``name`` of model directory ``d``, there and matching its sha256 in meta.json (else a ValueError)."""
    f = d / name
    if name not in hashes or not f.is_file():
        raise ValueError(f"checkpoint file {str(f)!r} is missing")
    if sha256(f) != hashes[name]:
        raise ValueError(f"checkpoint file {str(f)!r} is corrupted (sha256 does not match meta.json)")
    return f


def _join_chunks(d: Path, meta: dict, hashes: dict[str, str], head: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The replay's arrays: its head and its chunk files (each checked against its sha256) joined row-wise."""
    parts = [read_arrays(_checked(d, str(c.get("file")), hashes)) for c in meta["replay_chunks"]]
    keys = set(parts[0])
    if any(set(p) != keys for p in parts):
        raise ValueError(f"checkpoint {str(d)!r}: its replay chunks do not hold the same fields")
    return {**head, **{k: np.concatenate([p[k] for p in parts]) for k in sorted(keys)}}


# ------------------------------------------------------------------------------ torch state <-> flat
def module_arrays(prefix: str, module) -> dict[str, np.ndarray]:
    """A module's state dict as ``prefix.name`` -> numpy array."""
    return {f"{prefix}.{k}": v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def load_module(prefix: str, module, arrays: dict[str, np.ndarray], where: str) -> None:
    """Load ``prefix.*`` arrays into ``module`` strictly (names and shapes); ValueError otherwise."""
    import torch

    sd = module.state_dict()
    got = {k[len(prefix) + 1:]: v for k, v in arrays.items() if k.startswith(prefix + ".")}
    missing = sorted(set(sd) - set(got))
    extra = sorted(set(got) - set(sd))
    if missing or extra:
        raise ValueError(f"{where}: network {prefix!r} does not match this config "
                         f"(missing {missing[:4]}, unexpected {extra[:4]})")
    for k, v in got.items():
        if tuple(v.shape) != tuple(sd[k].shape):
            raise ValueError(f"{where}: {prefix}.{k} has shape {tuple(v.shape)}, this config expects "
                             f"{tuple(sd[k].shape)}")
    module.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in got.items()})


def optimizer_arrays(prefix: str, opt) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """An optimizer's state as (arrays, json): tensors by parameter index, the rest as JSON."""
    sd = opt.state_dict()
    arrays: dict[str, np.ndarray] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if hasattr(v, "detach"):
                arrays[f"{prefix}.{pid}.{k}"] = v.detach().cpu().numpy().copy()
            else:
                scalars.setdefault(str(pid), {})[k] = v
    groups = [{k: v for k, v in g.items()} for g in sd["param_groups"]]
    return arrays, {"param_groups": groups, "scalars": scalars}


def load_optimizer(prefix: str, opt, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Restore what :func:`optimizer_arrays` gave."""
    import torch

    state: dict[int, dict[str, Any]] = {}
    for k, v in arrays.items():
        if not k.startswith(prefix + "."):
            continue
        pid, name = k[len(prefix) + 1:].split(".", 1)
        state.setdefault(int(pid), {})[name] = torch.from_numpy(np.array(v))
    for pid, sc in meta.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(sc)
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def rng_state(rng: np.random.Generator) -> dict:
    """A numpy Generator's state (JSON-able)."""
    return rng.bit_generator.state


def rng_from_state(state: dict) -> np.random.Generator:
    """A numpy Generator restored from :func:`rng_state`."""
    g = np.random.Generator(getattr(np.random, state["bit_generator"])())
    g.bit_generator.state = state
    return g
