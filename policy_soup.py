"""Average the weights of several fine-tunes of one policy into one policy ("model soup").

    python policy_soup.py --ckpts runs/a/policy.safetensors runs/b/policy.safetensors --out runs/soup/policy.safetensors

The shipped policy's training chain holds one such average, of a policy and six fine-tunes of it among
walls (their logs: results/training/10_ft_speedx_wide.mcap, 11_soup_*.mcap), then trained on
(12_ft_soup.mcap). The result is an ordinary checkpoint (`policy.load_policy`): one network, one
policy. Its metadata is the first checkpoint's, with `soup_of` listing the ingredients and their weights.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import tyro

from envs.errors import run_cli
from envs.validation import check_args, refuse_overwrite
from policy import average, load_policy, save_policy, soup_weights


@dataclass
class Args:
    ckpts: list[str] = field(default_factory=list)
    """two or more policy checkpoints of one architecture; the first one's metadata is kept"""
    weights: list[float] | None = None
    """one weight per checkpoint, normalised to sum 1 (default: equal)"""
    out: str = "runs/soup/policy.safetensors"
    """where the averaged checkpoint is written (atomically)"""


def main(args: Args) -> None:
    refuse_overwrite({"--ckpts": args.ckpts}, {"--out": args.out})
    loaded = [load_policy(c) for c in args.ckpts]
    soup = average([agent for agent, _ in loaded], args.weights)
    weights = soup_weights(len(args.ckpts), args.weights)
    meta = {k: v for k, v in loaded[0][1].items() if k not in ("format", "obs_dim", "act_dim", "hidden")}
    meta["soup_of"] = [{"ckpt": c, "weight": w, "global_step": m.get("global_step")}
                       for c, w, (_, m) in zip(args.ckpts, weights, loaded)]
    save_policy(args.out, soup, meta)
    print(f"wrote {args.out}: the average of {len(args.ckpts)} policies")


if __name__ == "__main__":
    run_cli(lambda: main(check_args(tyro.cli(Args))))
