"""Blocks of evaluation episodes run on a Ray cluster, with the numbers a local run gives.

    python eval_corrected.py --plan results/plan_ant_maze.json --recipe maze --num-evals 50 --ray local
    ray start --head                       # one machine; `ray start --address HEAD:6379` on the others
    python eval_corrected.py --plan results/plan_ant_maze.json --recipe maze --num-evals 50 --ray auto

The corrected evaluation (`eval_corrected.py`, plans and baseline archives) and the planner's route
walks (`planner/route_choice.py`) run their episodes through `route_following.evaluate_units`. With
an executor from `open_executor`:

1. The driver splits the (unit, evaluation) episodes into blocks of `--batch`, each episode seeded
   by its pair (`route_following.episode_seed`), and reads back the blocks its journal holds
   (`episode_journal`); the rest go to `RayExecutor.run`.
2. The job (the controller: the policy and its routes, or the elites' MLPs; the layout and the
   targets) goes into Ray's object store once and is loaded into one `BlockWorker` actor per core:
   each holds its own `AntGoalSims` of one block's size, stepped on one thread.
3. Each worker holds `IN_FLIGHT` blocks (one runs while the next waits), and gets the next block as
   one comes back; the driver journals each block as it arrives, in whatever order.
4. A worker that dies (its process killed, its node lost) has its unfinished blocks given to the
   others and is replaced; a block's results are taken once, the first time they arrive.

An episode's numbers depend on its seed alone, not on the episodes beside it in a block
(`route_following.MIN_FORWARD_ROWS`), so a Ray run equals a local one episode for episode, and a
journal written by either resumes in the other. Ray is imported only here, and only when an
executor is opened (`pip install -e .[ray]`).
"""
from __future__ import annotations

import os
from collections import Counter, deque

from envs import UserError
from envs.validation import Range
from route_following import EpisodeJob, run_block

IN_FLIGHT = 2            # blocks queued on each worker: it starts the next while the driver takes the last
MAX_REPLACED = 3         # per worker: dead workers replaced before the run gives up
# the options the command lines add for Ray (`check_args(..., ranges=RAY_OPTION_RANGES)`)
RAY_OPTION_RANGES = {"ray_workers": Range(1, 100_000, integer=True)}


def open_executor(address: str | None, workers: int | None = None) -> RayExecutor | None:
    """None for `address` None (the blocks run in the calling process); else a `RayExecutor` on
    "local" (a Ray instance started here), "auto" (the cluster this machine is part of) or a head's
    address ("HOST:6379")."""
    return None if address is None else RayExecutor(address, workers)


class RayExecutor:
    """`workers` Ray actors (`BlockWorker`, one CPU each) that run `evaluate_units`' blocks.

    Joins the Ray instance this process is already connected to, if any; else starts a local one
    (`address="local"`, `workers` CPUs, default all cores) or connects to `address`. `workers`
    defaults to the cluster's CPUs. `close()` ends the actors (and the connection it opened)."""

    def __init__(self, address: str, workers: int | None = None):
        try:
            import ray
        except ImportError:
            raise UserError("--ray needs Ray: pip install -e .[ray]") from None
        if workers is not None and not RAY_OPTION_RANGES["ray_workers"].accepts(workers):
            raise UserError(f"--ray-workers must be a whole number of at least 1, got {workers}")
        self.ray = ray
        self.owned = not ray.is_initialized()
        if self.owned:
            try:
                if address == "local":
                    ray.init(address="local", num_cpus=workers or os.cpu_count(), include_dashboard=False)
                else:
                    ray.init(address=address)
            except (ConnectionError, ValueError, RuntimeError) as e:
                raise UserError(f"--ray {address}: cannot reach a Ray cluster ({e}); start one with "
                                "`ray start --head`, or give --ray local") from None
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.workers = workers or cpus
        if not 1 <= self.workers <= cpus:
            raise UserError(f"--ray-workers {self.workers}: the Ray cluster has {cpus} CPUs (one per worker)")
        self.actors: list = []            # live workers, each a (handle, pid)
        self.retried_blocks = 0           # blocks given to another worker after theirs died
        self.replaced_workers = 0
        self.blocks_done: Counter = Counter()   # blocks taken from each worker, by process id
        self._job_ref = None

    # --- workers ---------------------------------------------------------------------------------
    def _start_worker(self):
        """A fresh actor with the current job loaded (waits for it: a few seconds): (handle, pid)."""
        actor = _worker_class(self.ray).remote()
        return actor, self.ray.get(actor.load.remote(self._job_ref))

    def worker_pids(self) -> list[int]:
        """The process ids of the live workers (on their nodes)."""
        return [pid for _, pid in self.actors]

    def _replace(self, k: int) -> None:
        """Worker `k` died: end what is left of it and start another in its place."""
        self.replaced_workers += 1
        if self.replaced_workers > MAX_REPLACED * self.workers:
            raise UserError(f"Ray workers died {self.replaced_workers} times; the run stops (its journal keeps "
                            "the finished blocks: run again with --resume)")
        self.ray.kill(self.actors[k][0], no_restart=True)
        self.actors[k] = self._start_worker()

    # --- blocks ----------------------------------------------------------------------------------
    def run(self, job: EpisodeJob, blocks: list[tuple[int, list]]):
        """Yield (lo, results) once for each block (lo: its first episode's index, its episodes
        [(unit, evaluation)]), as the workers finish them (`route_following.run_block`)."""
        ray = self.ray
        queue = deque(blocks)
        if not queue:
            return
        self._job_ref = ray.put(job)
        used = min(self.workers, len(queue))
        while len(self.actors) < used:
            self.actors.append((_worker_class(ray).remote(), None))
        pids = ray.get([actor.load.remote(self._job_ref) for actor, _ in self.actors[:used]])
        self.actors[:used] = [(actor, pid) for (actor, _), pid in zip(self.actors, pids)]
        pending: dict = {}            # ObjectRef -> (worker index, lo, episodes)
        taken: set[int] = set()
        while queue or pending:
            for k in range(used):
                held = sum(w == k for w, _, _ in pending.values())
                for _ in range(min(IN_FLIGHT - held, len(queue))):
                    lo, chunk = queue.popleft()
                    pending[self.actors[k][0].run.remote(chunk)] = (k, lo, chunk)
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            k, lo, chunk = pending.pop(ref)
            try:
                out = ray.get(ref)
            except ray.exceptions.RayActorError:
                # the worker is gone with every block it held: they go back to the front of the queue
                lost = [(lo, chunk)]
                for r in [r for r, (w, _, _) in pending.items() if w == k]:
                    lost.append(pending.pop(r)[1:])
                self.retried_blocks += len(lost)
                queue.extendleft(reversed(lost))
                self._replace(k)
                continue
            if lo not in taken:
                taken.add(lo)
                self.blocks_done[self.actors[k][1]] += 1
                yield lo, out

    def close(self) -> None:
        for actor, _ in self.actors:
            self.ray.kill(actor, no_restart=True)
        self.actors = []
        if self.owned and self.ray.is_initialized():
            self.ray.shutdown()


_WORKER = None


def _worker_class(ray):
    """The `BlockWorker` actor class, made once Ray is imported."""
    global _WORKER
    if _WORKER is None:
        _WORKER = ray.remote(num_cpus=1, max_restarts=0)(BlockWorker)
    return _WORKER


class BlockWorker:
    """A Ray actor: one block-sized `AntGoalSims` on one thread and the job's controller; runs blocks."""

    def __init__(self):
        import torch
        torch.set_num_threads(1)      # one core per worker: the sims' thread and the policy's share it
        self.job, self.sims = None, None

    def load(self, job: EpisodeJob) -> int:
        """Take `job` and make its sims; returns this worker's process id."""
        self.job, self.sims = job, job.make_sims(nthread=1)
        return os.getpid()

    def run(self, chunk: list[tuple[int, int]]) -> dict:
        return run_block(self.job, self.sims, chunk)
