"""What every process-pool worker imports before its first job, imported once by the pool's fork server.

The local executor (:mod:`uavnav.experiments.executors`) starts its workers from a fork server where the platform
has one: this module is its preload, so that PyTorch, the ``torch._dynamo`` that every torch optimizer imports on
its first use, onnxruntime and the modules that train and evaluate are imported once, in that server, and each
worker forks with them already loaded (a spawned worker imports them itself, about 1.4 s of CPU each). Nothing
here runs a job or starts a thread: forking a process that holds threads is unsafe.
"""

from __future__ import annotations

import atexit
import gc
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")     # as run_job sets it before a spawned worker imports torch

PRELOAD = ("torch", "torch._dynamo", "onnxruntime", "safetensors.torch", "uavnav.agents.launch",
           "uavnav.agents.train", "uavnav.agents.dqn", "uavnav.agents.ddqn", "uavnav.agents.dpqn",
           "uavnav.agents.drqn", "uavnav.agents.layered_rqn", "uavnav.envs.vector", "uavnav.envs.single",
           "uavnav.eval.evaluation", "uavnav.eval.runner", "uavnav.eval.policy", "uavnav.eval.metrics",
           "uavnav.planners", "uavnav.planners.tracker", "uavnav.experiments.jobs")
"""The modules imported here, in this order: what training and evaluation jobs import (one that does not import
is skipped; the job then imports it itself, and meets its error there)."""


def preload(names: tuple[str, ...] = PRELOAD) -> list[str]:
    """Import ``names`` (those that fail to import are left out); the names imported."""
    import importlib

    done = []
    for name in names:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - the job that needs it imports it again and reports the error
            continue
        done.append(name)
    return done


def ready() -> list[str]:
    """A job that does nothing (the pool's warm-up): which of :data:`PRELOAD` this worker has loaded."""
    import sys

    return [name for name in PRELOAD if name in sys.modules]


def in_fork_server() -> bool:
    """Whether this process is multiprocessing's fork server (whose ``-c`` program runs ``forkserver.main``)."""
    import sys
    from multiprocessing import forkserver

    return getattr(sys.modules.get("__main__"), "main", None) is forkserver.main


def _exit_now() -> None:
    """Leave at once: what the fork server holds needs no clean-up, and unloading PyTorch takes a fifth of a second,
    which a caller reading the command's output waits for (the server holds the command's stdout and stderr)."""
    import sys

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    os._exit(0)


gc.disable()        # importing PyTorch allocates millions of objects that live as long as the process: collecting
LOADED = preload()  # them while they load costs a fifth of the import
"""What this process imported when it imported this module."""
gc.freeze()         # and collections skip them from now on, so the workers forked from here never touch (and so
gc.enable()         # copy) their pages, and collect only what their jobs make
if in_fork_server():
    atexit.register(_exit_now)      # the workers it forks leave through os._exit and never run it
