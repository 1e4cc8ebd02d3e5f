"""The suite's order over pytest-xdist workers: compute tests in parallel, then real-time alone.

The suite is two kinds of test. Most are compute: XLA compiles (about 80% of their time on the
2-core CI machine) and numerical checks, which run as well on two cores at once as on one.
The others fly the simulated Crazyflie in real time over UDP (``tests/hardware/``): a host loop
with 10-20 ms deadlines, a firmware simulator in a subprocess, and safety tests that time a
motor stop to within 100 ms of a fault. Those must not share the CPU with a compiling worker, or
their deadlines measure the machine's load rather than the code.

:class:`PhasedFileScheduling` keeps both properties. Phase 1 hands the compute test files to
every worker, one whole file at a time (module fixtures are built once, as in a serial run),
largest first. Phase 2 starts when no compute test is left anywhere: the real-time files all go
to one worker and the others shut down, so those tests run exactly as they do serially. A
file is real time when it lives under one of :data:`REALTIME_DIRS`.

It is active for ``--dist loadfile`` (the suite's default, ``pyproject.toml``); ``-n 0`` runs
the suite serially in one process, in collection order, as before.
"""

from __future__ import annotations

import os

from xdist.scheduler import LoadScopeScheduling

# test files under these folders fly in real time; they run after every other test, serially
REALTIME_DIRS = ("tests/hardware/",)

# at most this many workers for -n auto: the suite's memory (each worker holds its compiled
# programs, ~1-2 GB) and the real-time phase's one worker bound what more cores can give
MAX_AUTO_WORKERS = 4


def is_realtime(scope: str) -> bool:
    """Whether a test file (its node id's path part) runs in the real-time phase."""
    path = scope.replace(os.sep, "/")
    return any(path.startswith(d) or f"/{d}" in path for d in REALTIME_DIRS)


class PhasedFileScheduling(LoadScopeScheduling):
    """Load scheduling by test file in two phases: compute files on every worker, then the
    real-time files (:func:`is_realtime`) on one worker with the others shut down.

    Every event (a test done, a worker gone) re-plans all workers (:meth:`_balance`). An xdist
    worker holds its last assigned test back until it gets more work or is told to shut down,
    so a worker left with one pending test is waiting on the scheduler, never running it.
    """

    def __init__(self, config, log=None):
        super().__init__(config, log)
        self._realtime_node = None

    def _split_scope(self, nodeid: str) -> str:
        return nodeid.split("::", 1)[0]

    def schedule(self) -> None:
        assert self.collection_is_completed
        if self.collection is not None:
            self._balance()
            return
        if not self._check_nodes_have_same_collection():
            self.log("**Different tests collected, aborting run**")
            return
        self.collection = list(next(iter(self.registered_collections.values())))
        units: dict[str, dict[str, bool]] = {}
        for nodeid in self.collection:
            units.setdefault(self._split_scope(nodeid), {})[nodeid] = False
        # compute files first, the most tests first (usually the longest); real-time files
        # last, in collection order
        compute = sorted(
            (u for u in units.items() if not is_realtime(u[0])), key=lambda u: -len(u[1])
        )
        realtime = [u for u in units.items() if is_realtime(u[0])]
        self.workqueue.update(compute + realtime)
        self._balance()

    def remove_node(self, node):
        crashitem = super().remove_node(node)
        self._balance()
        return crashitem

    def _reschedule(self, node) -> None:
        self._balance()

    def _pending(self, node) -> int:
        return self._pending_of(self.assigned_work[node])

    def _balance(self) -> None:
        """Give work to every worker that can take it, per the phase the run is in."""
        # a crashed worker's file goes back to the queue's end: keep compute files first
        queued = list(self.workqueue.items())
        self.workqueue.clear()
        self.workqueue.update(sorted(queued, key=lambda u: is_realtime(u[0])))
        live = [n for n in self.nodes if not n.shutting_down]
        if not self.workqueue:
            for node in live:
                node.shutdown()  # it runs what it still holds, then exits
            return
        # phase 1: compute files, whole, to each worker with at most 2 tests left (one
        # running, one held back), until it has more or none are queued
        for node in live:
            while self._pending(node) <= 2 and self.workqueue:
                if is_realtime(next(iter(self.workqueue))):
                    break
                self._assign_work_unit(node)
        if not self.workqueue or not is_realtime(next(iter(self.workqueue))):
            return
        # phase 2: only real-time files are queued. One worker (the one with the least left)
        # takes them all once no other worker has a test left; the others shut down now
        if self._realtime_node not in self.assigned_work or self._realtime_node.shutting_down:
            if not live:
                return
            self._realtime_node = min(live, key=self._pending)
            for node in live:
                if node is not self._realtime_node:
                    node.shutdown()
        node = self._realtime_node
        others_busy = any(self._pending(n) for n in self.nodes if n is not node)
        if others_busy or self._pending(node) > 1:
            return
        while self.workqueue:
            self._assign_work_unit(node)


def make_scheduler(config, log):
    """The scheduler for ``--dist loadfile`` (None otherwise: xdist's own)."""
    if config.getvalue("dist") != "loadfile":
        return None
    return PhasedFileScheduling(config, log)


def auto_workers(config) -> int:
    """Workers for ``-n auto``: the cores, at most :data:`MAX_AUTO_WORKERS`."""
    return max(1, min(MAX_AUTO_WORKERS, os.cpu_count() or 1))
