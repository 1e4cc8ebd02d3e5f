"""The suite's two-phase xdist scheduler (tests/phases.py), driven by simulated workers.

A :class:`Worker` behaves as an xdist worker does towards its scheduler: it runs the test ids it
is sent one at a time, in order, but holds the last one back until it is sent more or told to
shut down (pytest needs the next item before it can finish the current one). The run loop steps
the workers round robin, one test each, and records the order in which
the scheduler saw the tests complete, and on which worker.
"""

from __future__ import annotations

import pytest

pytest.importorskip("xdist")

from tests.phases import PhasedFileScheduling, is_realtime  # noqa: E402

COMPUTE = {"tests/a/test_big.py": 7, "tests/a/test_one.py": 1, "tests/b/test_mid.py": 3}
REALTIME = {"tests/hardware/test_x.py": 4, "tests/hardware/test_y.py": 2}


class Config:
    """What the scheduler reads of pytest's config: the worker specs and the dist mode."""

    def __init__(self, workers: int):
        self.values = {"tx": [f"{workers}*popen"], "dist": "loadfile"}

    def getvalue(self, name):
        return self.values[name]


class Worker:
    def __init__(self, name: str):
        self.gateway = type("Gateway", (), {"id": name})()
        self.name = name
        self.queue: list[int] = []
        self.shutting_down = False
        self.exited = False

    def send_runtest_some(self, indices):
        assert not self.shutting_down, f"{self.name} got work after shutdown"
        self.queue.extend(indices)

    def shutdown(self):
        self.shutting_down = True

    def runnable(self) -> bool:
        return len(self.queue) > 1 or (self.queue and self.shutting_down)

    def __repr__(self):
        return self.name


def collection(realtime: bool = True) -> list[str]:
    ids = []
    for path, n in {**COMPUTE, **(REALTIME if realtime else {})}.items():
        ids += [f"{path}::test_{i}" for i in range(n)]
    return ids


def run(workers: int, crash_after: int | None = None, realtime: bool = True):
    """Runs the collection on ``workers`` simulated workers: ``[(tick, worker, id)]`` in the
    order the scheduler was told of each completion.

    ``crash_after``: the first worker dies after that many tests (its held tests go back).
    ``realtime=False``: compute files only (a run of a few test files)."""
    sched = PhasedFileScheduling(Config(workers))
    ids = collection(realtime)
    nodes = [Worker(f"gw{i}") for i in range(workers)]
    for node in nodes:
        sched.add_node(node)
        sched.add_node_collection(node, ids)
    sched.schedule()
    ran, tick = [], 0
    while any(not n.exited for n in nodes):
        tick += 1
        assert tick < 1000, f"deadlock: {[(n, n.queue, n.shutting_down) for n in nodes]}"
        progressed = False
        for node in [n for n in nodes if not n.exited]:
            if crash_after is not None and node is nodes[0] and len(ran) >= crash_after:
                node.exited, crash_after = True, None
                sched.remove_node(node)
                progressed = True
                continue
            if node.runnable():
                index = node.queue.pop(0)
                ran.append((tick, node.name, ids[index]))
                sched.mark_test_complete(node, index)
                progressed = True
            elif node.shutting_down and not node.queue:
                node.exited = True
                sched.remove_node(node)
                progressed = True
        if not progressed and not any(n.runnable() for n in nodes if not n.exited):
            pytest.fail(f"deadlock: {[(n, n.queue, n.shutting_down) for n in nodes]}")
    return ran


@pytest.mark.parametrize("workers", [1, 2, 3, 4])
def test_every_test_runs_once_and_real_time_runs_alone_after_compute(workers):
    ran = run(workers)
    ids = [i for _, _, i in ran]
    assert sorted(ids) == sorted(collection())
    # order in `ran` is the order of completions the scheduler saw
    realtime = [(k, w) for k, (_, w, i) in enumerate(ran) if is_realtime(i)]
    compute = [k for k, (_, _, i) in enumerate(ran) if not is_realtime(i)]
    assert len({w for _, w in realtime}) == 1, "the real-time files share one worker"
    assert min(k for k, _ in realtime) > max(compute), (
        "a real-time test ran while a compute test was still running"
    )
    if workers > 1:  # the compute phase used more than one worker
        assert len({w for _, w, i in ran if not is_realtime(i)}) > 1


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_a_run_without_real_time_files_drains_and_ends(workers):
    """The last compute files handed out leave the queue empty: the scheduler must not look for
    a real-time file in it (it raised StopIteration there, an INTERNALERROR of pytest)."""
    ran = run(workers, realtime=False)
    assert sorted(i for _, _, i in ran) == sorted(collection(realtime=False))


def test_compute_files_are_spread_whole_over_the_workers():
    ran = run(2)
    owner = {}
    for _, w, i in ran:
        owner.setdefault(i.split("::")[0], set()).add(w)
    assert all(len(ws) == 1 for ws in owner.values()), owner
    assert len(set().union(*(owner[f] for f in COMPUTE))) == 2, "both workers computed"


def test_a_crashed_workers_file_is_run_again_and_real_time_still_runs_alone():
    ran = run(2, crash_after=3)
    ids = [i for _, _, i in ran]
    assert set(ids) == set(collection())
    realtime = [(k, w) for k, (_, w, i) in enumerate(ran) if is_realtime(i)]
    last_compute = max(k for k, (_, _, i) in enumerate(ran) if not is_realtime(i))
    assert len({w for _, w in realtime}) == 1 and min(k for k, _ in realtime) > last_compute
