"""Random policies: the floor every QD baseline must clear (no variation, no learning).

    python baselines/random_policies.py --env ant_trap --total-env-steps 2000000

Each iteration evaluates `batch_size` fresh random networks (the same 128-128 MLPs and LeCun-uniform
init as the baselines' first iteration, baselines/elites.py) and inserts them into the grid archive.
What a method's search archive holds beyond this one's at the same env-step budget is what its
variation has found; the rest is what random motor noise reaches from the start.

Writes runs/random_policies_<env>_<seed>/ like the other baselines (archive.safetensors, state.pt,
metrics.mcap, snapshots/); `--resume` continues it.
"""
from __future__ import annotations

from baselines.elites import QDArgs, QDRun, parse_qd_args
from envs import run_cli

METHOD = "Random policies"


def main() -> None:
    args = parse_qd_args(QDArgs, METHOD, __doc__.split("\n\n")[0])
    run = QDRun(METHOD, args)

    def iterate() -> None:
        # the run's own generator, saved in its checkpoint: a resumed run draws the same networks
        offspring = run.policies.init(args.batch_size, run.rng)
        run.tell(offspring, run.evaluate(offspring))
    run.loop(iterate)


if __name__ == "__main__":
    run_cli(main)
