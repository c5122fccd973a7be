"""Episode journals: an evaluation's results written batch by batch, so a stopped run resumes.

`route_following.evaluate_units` runs its episodes in fixed batches; with a journal it appends each
finished batch's per-episode results to a JSON-lines file, and a run given `resume=True` reads them
back instead of simulating those batches again. The planner's walks (`dijkstra_planner.py
--route-trials`, tens of minutes on AntTrap) and `eval_corrected.py` both journal this way.

The first line is a header, {"key": <fingerprint>, "episodes": E}: a SHA-256 over everything that
decides the episodes (the policy's weights, the routes or elites, the layout, seeds, batch size).
A journal whose key differs was written for other episodes and is refused, never mixed in. Each
further line is {"lo": index of the batch's first episode, "results": {name: list per episode}}.
A line cut short by a killed process is dropped on resume (its batch runs again).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch

from envs import UserError
from envs.validation import read_text
from policy import atomic_write


def fingerprint(*parts) -> str:
    """SHA-256 (hex) of `parts`: arrays and tensors by dtype, shape and bytes, dicts by sorted key,
    sequences item by item, anything else by its repr."""
    h = hashlib.sha256()

    def feed(x):
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        if isinstance(x, np.ndarray):
            h.update(f"array{x.dtype.str}{x.shape}".encode())
            h.update(np.ascontiguousarray(x).tobytes())
        elif isinstance(x, dict):
            h.update(b"dict")
            for k in sorted(x, key=str):
                feed(str(k))
                feed(x[k])
        elif isinstance(x, (list, tuple)):
            h.update(f"seq{len(x)}".encode())
            for v in x:
                feed(v)
        else:
            h.update(f"{type(x).__name__}:{x!r};".encode())
    feed(parts)
    return h.hexdigest()


class EpisodeJournal:
    """The finished batches of one evaluation (`done`: {first episode index: {name: array}}), and
    the file they are appended to.

    `resume=False` starts the file afresh; `resume=True` keeps the batches of a journal with the same
    `key` and refuses one with another."""

    def __init__(self, path: str | Path, key: str, episodes: int, resume: bool = False):
        self.path = Path(path)
        self.done: dict[int, dict[str, np.ndarray]] = {}
        header = {"key": key, "episodes": episodes}
        lines = [json.dumps(header)]
        if resume and self.path.exists():
            lines = self._read(header)
        # rewritten whole (atomically), so that a line cut short is gone before new ones follow it
        atomic_write(self.path, lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
        self._file = open(self.path, "a")

    def _read(self, header: dict) -> list[str]:
        lines = read_text(self.path, "--resume: the journal").splitlines()
        try:
            found = json.loads(lines[0]) if lines else None
        except json.JSONDecodeError:
            found = None
        if found != header:
            raise UserError(f"--resume: the journal {self.path} was written for other episodes (another policy, "
                            "plan, seed or number of evaluations); delete it, or run without --resume")
        kept = lines[:1]
        for line in lines[1:]:
            try:
                rec = json.loads(line)
                lo, results = rec["lo"], rec["results"]
                batch = {k: np.asarray(v) for k, v in results.items()}
            except (json.JSONDecodeError, KeyError, TypeError, AttributeError, ValueError):
                continue            # the last line of a killed run (or a damaged one): its episodes run again
            if not isinstance(lo, int) or isinstance(lo, bool) or not 0 <= lo < header["episodes"]:
                continue
            self.done[lo] = batch
            kept.append(line)
        return kept

    def record(self, lo: int, results: dict[str, np.ndarray]) -> None:
        """Append the batch whose first episode is `lo` and make it durable before going on."""
        self._file.write(json.dumps({"lo": lo, "results": {k: np.asarray(v).tolist() for k, v in results.items()}})
                         + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()
