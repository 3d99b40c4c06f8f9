"""Print total and trainable parameter counts of a named model under a training stage, built on ``meta``.

    python scripts/count_params.py --model siglip-224px+7b --strategy lora --lora-rank 32
    {"model": "siglip-224px+7b", "strategy": "lora", "total_params": ..., "trainable_params": ...}
"""

from __future__ import annotations

import argparse
import json

from prismatic.conf.models import ModelConfig
from prismatic.models.action_heads import HEADS
from prismatic.training.param_count import count
from prismatic.training.stages import STAGES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help=f"one of {sorted(ModelConfig.get_known_choices())}")
    parser.add_argument("--strategy", default="full", choices=STAGES)
    parser.add_argument("--lora-rank", type=int, default=32)
    parser.add_argument("--head", default="tokens", choices=list(HEADS))
    parser.add_argument("--action-chunk", type=int, default=1)
    args = parser.parse_args()
    print(json.dumps(count(args.model, args.strategy, args.lora_rank, args.head, args.action_chunk)))


if __name__ == "__main__":
    main()
