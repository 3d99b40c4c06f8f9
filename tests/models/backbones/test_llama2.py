import pytest

from prismatic.models.backbones.llm.llama2 import (
    PAD_TOKEN,
    TINY_TOKENIZER_DIR,
    llm_text_config,
    load_tokenizer,
    padded_vocab_size,
)
from prismatic.vla.prompting import PurePromptBuilder, VicunaV01PromptBuilder, vla_prompt


def test_llama2_7b_config_written_in_code() -> None:
    cfg = llm_text_config("llama2-7b-pure", vocab_size=padded_vocab_size(32001), pad_token_id=32000)
    assert (cfg.vocab_size, cfg.hidden_size, cfg.num_hidden_layers, cfg.num_attention_heads) == (32064, 4096, 32, 32)
    assert (cfg.intermediate_size, cfg.max_position_embeddings, cfg.rms_norm_eps) == (11008, 2048, 1e-6)
    assert cfg.rope_parameters["rope_theta"] == 10000.0 and cfg.pad_token_id == 32000


def test_padded_vocab() -> None:
    assert padded_vocab_size(32001) == 32064 and padded_vocab_size(1281) == 1344 and padded_vocab_size(64) == 64


def test_tiny_tokenizer_is_llama_like_and_small() -> None:
    size = sum(f.stat().st_size for f in TINY_TOKENIZER_DIR.iterdir())
    assert size < 1_000_000
    tok = load_tokenizer(TINY_TOKENIZER_DIR)
    assert (tok.bos_token_id, tok.eos_token_id, tok.vocab_size) == (1, 2, 1280)
    assert tok.pad_token == PAD_TOKEN and tok.pad_token_id == 1280 and tok.padding_side == "right"
    ids = tok("open the drawer").input_ids
    assert ids[0] == 1 and ids[-1] != 2  # BOS prepended, no EOS
    # byte fallback: an unseen character round-trips through byte pieces
    assert tok.decode(tok("zebra ✓").input_ids, skip_special_tokens=True) == "zebra ✓"
    # the bare "▁" and the prompt's pieces stay clear of the 256 ids that become action bins
    space = tok.convert_tokens_to_ids("▁")
    assert space < 1280 - 256 and max(tok(vla_prompt("push the puck to the goal")).input_ids) < 1280 - 256


def test_missing_tokenizer_dir_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_tokenizer(tmp_path / "nope")


def test_prompt_builders() -> None:
    assert vla_prompt("Open The Drawer") == "In: What action should the robot take to open the drawer?\nOut:"
    pure = PurePromptBuilder().add_turn("human", "hi").add_turn("gpt", "yo").get_prompt()
    assert pure == "In: hi\nOut: yo</s>\n"
    vicuna = VicunaV01PromptBuilder().add_turn("human", "hi").get_prompt()
    assert vicuna.endswith("USER: hi ASSISTANT:") and vicuna.startswith("A chat between a curious user")
    with pytest.raises(ValueError, match="must be from 'human'"):
        PurePromptBuilder().add_turn("gpt", "x")
