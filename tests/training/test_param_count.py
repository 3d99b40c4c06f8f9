"""prismatic.training.param_count reproduces the paper's parameter counts (its command line,
``scripts/count_params.py``, runs in ``tests/scripts/test_cli.py``)."""

import pytest

from prismatic.training.param_count import count

# The paper's parameter-efficient fine-tuning table (millions of trainable parameters), SPEC §7
PAPER = {("full", 32): 7188.1, ("last-layer", 32): 465.1, ("frozen-vision", 32): 6760.4, ("sandwich", 32): 914.2,
         ("lora", 32): 97.6, ("lora", 64): 195.2}


@pytest.mark.parametrize(("strategy", "rank"), list(PAPER))
def test_siglip_7b_counts_reproduce_the_paper(strategy: str, rank: int) -> None:
    out = count("siglip-224px+7b", strategy, rank)
    assert out["trainable_params"] / 1e6 == pytest.approx(PAPER[(strategy, rank)], rel=0.005)


def test_fused_7b_has_about_7_54_billion_parameters() -> None:
    assert count("prism-dinosiglip-224px+7b", "full")["total_params"] / 1e9 == pytest.approx(7.54, rel=0.005)



def test_the_fast_head_adds_no_parameters_to_the_7b() -> None:
    """FAST decodes with the LM head, as the release's tokens do: the same counts, the head named."""
    from prismatic.training.param_count import count

    tokens, fast = count("prism-dinosiglip-224px+7b", "full"), count("prism-dinosiglip-224px+7b", "full", head="fast",
                                                                    action_chunk=8)
    assert fast["total_params"] == tokens["total_params"] and fast["head_params"] == 0
    assert (fast["head"], fast["action_chunk"]) == ("fast", 8)
