"""MAP-Elites with the iso+line-DD variation, on this project's MuJoCo ant tasks.

    python baselines/map_elites.py --env ant_trap --total-env-steps 10000000
    python baselines/map_elites.py --env ant_trap --run-name me_trap --resume   # after a stop
    python eval_corrected.py --archive runs/map_elites_ant_trap_0/archive.safetensors

Each solution is a deterministic 128-128 tanh MLP (baselines/elites.py) observing the torso xy
normalised by the bounds and the ant's state; fitness = the QDax task reward summed over the
episode, descriptor = final torso xy. The archive is the layout's grid (pyribs GridArchive);
offspring come from pyribs' IsoLineEmitter (Vassiliades & Mouret 2018: x_i + sigma_iso N(0, I) +
sigma_line N(0, 1) (x_j - x_i), iso sigma 0.005 and line sigma 0.05 as in QDax), the first
iteration from `init_batch` random networks. All offspring of an iteration run together in the
native vector env, their forward passes as one batched matrix product per layer.

Writes runs/<run-name>/: archive.safetensors (elites, weights only), state.pt, metrics.mcap.
"""
from __future__ import annotations

from baselines.elites import QDArgs, QDRun, parse_qd_args
from envs import run_cli

METHOD = "MAP-Elites"


def main() -> None:
    args = parse_qd_args(QDArgs, METHOD, __doc__.split("\n\n")[0])
    run = QDRun(METHOD, args)

    def iterate() -> None:
        offspring = run.emitter.ask()
        run.tell(offspring, run.evaluate(offspring))
    run.loop(iterate)


if __name__ == "__main__":
    run_cli(main)
