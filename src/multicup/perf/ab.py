"""The A/B benchmark: the same workloads timed in the checkouts being compared, their processes
alternating, so that the ratios come from one run of a machine whose speed drifts (``docs/benchmarks.md``).

A checkout is a folder with ``src/multicup`` or a git commit of this repository (checked out with
``git worktree`` into a temporary folder and removed afterwards). Each round runs one fresh process per
checkout (:mod:`multicup.perf.ab_worker`, the order reversed every other round); a process reports
the median of ``repeats`` runs of each workload after a warm-up. The table gives, per workload, the
median over rounds for each checkout and the ratio of the last checkout to the first.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from statistics import median
from typing import Callable, Iterator

from multicup.errors import InputError, MulticupError
from multicup.perf.workloads import Workload, write_workloads

WORKER = Path(__file__).with_name("ab_worker.py")


@dataclass(frozen=True)
class Tree:
    """One checkout: ``label`` (as given) and ``src``, the folder that holds its ``multicup`` package."""

    label: str
    src: Path


def this_tree() -> Tree:
    """The checkout this process runs."""
    import multicup

    return Tree("this tree", Path(multicup.__file__).resolve().parents[1])


@contextlib.contextmanager
def checkout(ref: str, repo: str | Path | None = None) -> Iterator[Tree]:
    """``ref`` as a :class:`Tree`: a folder with ``src/multicup`` as it is, else a commit of ``repo`` (default:
    the git checkout this package runs from) checked out into a temporary worktree, removed on exit.

    Raises
    ------
    InputError
        If ``ref`` is neither a checkout folder nor a commit of the repository.
    """
    folder = Path(ref)
    if (folder / "src" / "multicup" / "__init__.py").is_file():
        yield Tree(ref, (folder / "src").resolve())
        return
    root = Path(repo) if repo is not None else this_tree().src.parent
    if not (root / ".git").exists():
        raise InputError(f"--against {ref!r}: not a checkout folder (no src/multicup), and {root} is not a git "
                         "checkout to take a commit from")
    try:
        subprocess.run(["git", "-C", str(root), "rev-parse", "--verify", "--quiet", f"{ref}^{{commit}}"],
                       check=True, capture_output=True, text=True)
    except (subprocess.CalledProcessError, FileNotFoundError):
        raise InputError(f"--against {ref!r}: not a checkout folder and not a commit of {root}") from None
    with tempfile.TemporaryDirectory(prefix="multicup-ab-") as tmp:
        wt = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", "--quiet", str(wt), ref],
                       check=True, capture_output=True, text=True)
        try:
            yield Tree(ref, wt / "src")
        finally:
            subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(wt)], capture_output=True)


@dataclass
class ABResult:
    """What :func:`run_ab` measured.

    Attributes
    ----------
    trees : the checkouts' labels, in the table's order (ratios are last / first)
    times : workload key ("NAME/network", "NAME/GRIPPER") -> per tree, the per-round medians (ms)
    best : plan key -> per tree, the best grasp of its last round (None: no grasp)
    peak_mb : per tree, the largest peak resident memory of its processes (MB)
    rounds : int
    """

    trees: list[str]
    times: dict[str, list[list[float]]] = field(default_factory=dict)
    best: dict[str, list[dict | None]] = field(default_factory=dict)
    peak_mb: list[float] = field(default_factory=list)
    rounds: int = 0

    def median(self, key: str, tree: int) -> float:
        return median(self.times[key][tree]) if self.times[key][tree] else float("nan")

    def ratio(self, key: str) -> float:
        return self.median(key, len(self.trees) - 1) / self.median(key, 0)

    def same_best(self, key: str, tree: int = 0) -> bool | None:
        """``tree`` planned the same best grasp as the last tree (None for a network row): the same mode,
        objects and active cups, the TCP within 0.1 mm and the score to 1e-4."""
        if key not in self.best:
            return None
        return self.best[key][tree] == self.best[key][-1]

    def rows(self) -> list[dict]:
        """One dict per workload: ``key``, ``ms`` (per tree), ``range`` (per tree: min, max over rounds),
        ``ratio`` (last / first tree), ``same_best`` (per tree but the last: :meth:`same_best`)."""
        n = len(self.trees)
        return [{"key": k, "ms": [self.median(k, i) for i in range(n)],
                 "range": [(min(v), max(v)) if v else (float("nan"),) * 2 for v in self.times[k]],
                 "ratio": self.ratio(k), "same_best": [self.same_best(k, i) for i in range(n - 1)]} for k in self.times]

    def to_dict(self) -> dict:
        return {"trees": self.trees, "rounds": self.rounds, "peak_mb": self.peak_mb, "rows": self.rows()}


def run_ab(trees: list[Tree], workloads: list[Workload], *, rounds: int = 3, repeats: int = 3,
           grippers: tuple[str, ...] = ("two-cup", "four-cup"), timeout_s: float = 1800.0,
           progress: Callable[[str], None] | None = None) -> ABResult:
    """Time ``workloads`` in each of ``trees``, one fresh process per tree and round, alternating.

    Raises
    ------
    InputError
        For no trees, no workloads, or ``rounds`` / ``repeats`` below 1.
    MulticupError
        When a worker process fails (its last line of stderr is named) or runs past ``timeout_s``.
    """
    if not trees:
        raise InputError("run_ab needs at least one checkout")
    if not workloads:
        raise InputError("run_ab needs at least one workload")
    if rounds < 1 or repeats < 1:
        raise InputError(f"rounds and repeats must be >= 1, got {rounds} and {repeats}")
    res = ABResult([t.label for t in trees], rounds=rounds, peak_mb=[0.0] * len(trees))
    with tempfile.TemporaryDirectory(prefix="multicup-ab-frames-") as tmp:
        write_workloads(workloads, tmp)
        for r in range(rounds):
            order = list(range(len(trees))) if r % 2 == 0 else list(range(len(trees)))[::-1]
            for i in order:
                out = _worker(trees[i], tmp, repeats, grippers, timeout_s)
                for k, v in out["times"].items():
                    res.times.setdefault(k, [[] for _ in trees])[i].append(float(v))
                for k, v in out["best"].items():
                    res.best.setdefault(k, [None] * len(trees))[i] = v
                res.peak_mb[i] = max(res.peak_mb[i], float(out.get("peak_mb", 0.0)))
                if progress is not None:
                    progress(f"round {r + 1}/{rounds}: {trees[i].label} done")
    return res


def _worker(tree: Tree, folder: str, repeats: int, grippers, timeout_s: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree.src))
    cmd = [sys.executable, str(WORKER), folder, str(repeats), *grippers]
    try:  # (subprocess.run kills the child on a timeout or an interrupt: nothing outlives the benchmark)
        done = subprocess.run(cmd, env=env, cwd=folder, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise MulticupError(f"the benchmark process of {tree.label} ran past {timeout_s:.0f} s") from None
    if done.returncode != 0 or not done.stdout.strip():
        tail = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise MulticupError(f"the benchmark process of {tree.label} failed (exit {done.returncode}): {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def summary(res: ABResult, real: set[str]) -> dict[str, float]:
    """Geometric means of the ratios: the network and the plans on the real frames named in ``real``, the
    plans on the other workloads, and end to end (network + each gripper's plan) on the real frames with a
    network row."""
    import math

    def gmean(xs: list[float]) -> float:
        xs = [x for x in xs if x == x and x > 0]
        return math.exp(sum(math.log(x) for x in xs) / len(xs)) if xs else float("nan")

    last = len(res.trees) - 1
    net, plan_real, plan_other, e2e = [], [], [], []
    for k in res.times:
        name, what = k.split("/", 1)
        r = res.ratio(k)
        if what == "network":
            net.append(r)
        elif name in real:
            plan_real.append(r)
            nk = f"{name}/network"
            if nk in res.times:
                e2e.append((res.median(nk, last) + res.median(k, last)) / (res.median(nk, 0) + res.median(k, 0)))
        else:
            plan_other.append(r)
    return {"network_real": gmean(net), "plan_real": gmean(plan_real), "plan_other": gmean(plan_other),
            "end_to_end_real": gmean(e2e)}
