"""Quick-start variant names: the default keeps the first release's name, inputs and chunking are in the names,
execute_steps only in the results name (variants that differ only there share a trained model), and different
variants get different names."""

from __future__ import annotations

import json

import pytest

from prismatic.eval.metaworld.variants import QuickstartVariant


def test_names_and_flags() -> None:
    default = QuickstartVariant()
    assert default.name == default.run_name == "metaworld" and default.is_first_release
    assert default.inputs == ["primary"] and default.inputs_label == "third-person"
    full = QuickstartVariant("l1", 8, 4, wrist=True, proprio=True)
    assert full.run_name == "metaworld-l1-k8-wrist-proprio" and full.name == "metaworld-l1-k8-x4-wrist-proprio"
    assert full.inputs == ["primary", "wrist", "proprio"] and full.head_label == "l1 K=8, execute 4"
    assert full.quickstart_args() == ["--head", "l1", "--action-chunk", "8", "--execute-steps", "4", "--wrist",
                                      "--proprio"]
    # every field spelled out: the first release's configuration stays itself whatever the quick start's defaults
    assert default.quickstart_args() == ["--head", "tokens", "--action-chunk", "1", "--execute-steps", "1",
                                         "--no-wrist", "--no-proprio"]
    # the execute steps train into the checkpoint's policy settings, where every consumer reads them
    assert full.train_args() == ["--vla.action_head", "l1", "--vla.action_chunk", "8", "--vla.execute_steps", "4",
                                 "--vla.camera_views", "[primary, wrist]", "--vla.proprio_dim", "4"]
    assert QuickstartVariant(wrist=True).name == "metaworld-wrist" and QuickstartVariant("l1", 8, 8) == QuickstartVariant("l1", 8)
    constant = QuickstartVariant(wrist=True, lr_schedule="constant")
    assert constant.name == constant.run_name == "metaworld-wrist-constant-lr" and not constant.is_first_release
    assert constant.quickstart_args()[-4:] == ["--wrist", "--no-proprio", "--lr-schedule", "constant"]
    assert constant.train_args()[-2:] == ["--vla.lr_schedule", "constant"] and "lr" not in " ".join(default.train_args())
    assert constant.head_label == "tokens K=1, constant lr"
    aug = QuickstartVariant(image_aug=True)
    assert aug.name == aug.run_name == "metaworld-aug" and not aug.is_first_release and aug.inputs == ["primary"]
    assert aug.quickstart_args()[-1] == "--image-aug" and aug.train_args()[-2:] == ["--vla.image_aug", "true"]
    assert "image_aug" not in " ".join(default.train_args()) and aug.head_label == "tokens K=1, image aug"
    assert QuickstartVariant(wrist=True, image_aug=True, lr_schedule="constant").name == "metaworld-wrist-aug-constant-lr"
    ema = QuickstartVariant("l1", 8, 4, wrist=True, ema=True)
    assert (ema.name, ema.run_name) == ("metaworld-l1-k8-x4-wrist-ema", "metaworld-l1-k8-wrist-ema")
    assert ema.quickstart_args()[-1] == "--ema" and ema.train_args()[-2:] == ["--vla.ema_decay", "0.999"]
    assert "ema" not in " ".join(default.train_args()) and ema.head_label == "l1 K=8, execute 4, EMA 0.999"
    peak = QuickstartVariant("l1", 8, 4, wrist=True, learning_rate=5e-4)
    assert (peak.name, peak.run_name) == ("metaworld-l1-k8-x4-wrist-lr0.0005", "metaworld-l1-k8-wrist-lr0.0005")
    assert peak.quickstart_args()[-2:] == ["--learning-rate", "0.0005"]
    assert peak.train_args()[-2:] == ["--vla.learning_rate", "0.0005"] and peak.head_label.endswith("peak lr 0.0005")
    assert "learning" not in " ".join(default.train_args() + default.quickstart_args())
    assert QuickstartVariant(learning_rate=2e-5, lr_schedule="constant", ema=True).name == "metaworld-lr2e-05-constant-lr-ema"
    rerun = QuickstartVariant("l1", 8, 4, wrist=True, train_seed=8)
    assert (rerun.name, rerun.run_name) == ("metaworld-l1-k8-x4-wrist-ts8", "metaworld-l1-k8-wrist-ts8")
    assert rerun.quickstart_args()[-2:] == ["--train-seed", "8"] and rerun.train_args()[-2:] == ["--seed", "8"]
    assert rerun.head_label.endswith("trainer seed 8") and "--seed" not in default.train_args()
    assert QuickstartVariant(train_seed=0).name == "metaworld-ts0"  # seed 0 is a seed, not "the default"
    half = QuickstartVariant("l1", 8, 4, wrist=True, batch_size=16, train_seed=8)
    assert (half.name, half.run_name) == ("metaworld-l1-k8-x4-wrist-b16-ts8", "metaworld-l1-k8-wrist-b16-ts8")
    assert half.quickstart_args()[-4:] == ["--train-seed", "8", "--batch-size", "16"]
    assert half.train_args()[-8:] == ["--vla.global_batch_size", "16", "--vla.per_device_batch_size", "16",
                                      "--vla.max_steps", "5000", "--vla.warmup_steps", "200"]  # the recipe's samples
    assert half.head_label == "l1 K=8, execute 4, batch 16, trainer seed 8"
    assert QuickstartVariant(batch_size=32) == QuickstartVariant() and QuickstartVariant(batch_size=32).name == "metaworld"  # the recipe's batch


def test_the_recipe_constants_are_the_registered_recipes() -> None:
    from prismatic.conf.vla import VLAConfig
    from prismatic.eval.metaworld.variants import RECIPE_BATCH, RECIPE_STEPS, RECIPE_WARMUP

    recipe = VLAConfig.named("tiny+mx-metaworld")
    assert (recipe.global_batch_size, recipe.per_device_batch_size, recipe.max_steps, recipe.warmup_steps) == (
        RECIPE_BATCH, RECIPE_BATCH, RECIPE_STEPS, RECIPE_WARMUP)


DISTINCT = [QuickstartVariant(), QuickstartVariant(wrist=True), QuickstartVariant(proprio=True),
            QuickstartVariant("l1", 8),
            QuickstartVariant("l1", 8, 4, True, True), QuickstartVariant("tokens-parallel", 4, 2, True),
            QuickstartVariant(lr_schedule="constant"), QuickstartVariant("l1", 8, 4, True, True, "constant"),
            QuickstartVariant(image_aug=True), QuickstartVariant("l1", 8, 4, True, False, "constant", True),
            QuickstartVariant("l1", 8, 4, True, ema=True), QuickstartVariant(image_aug=True, ema=True),
            QuickstartVariant("l1", 8, 4, True, learning_rate=5e-4),
            QuickstartVariant(image_aug=True, lr_schedule="constant", learning_rate=3e-5, ema=True),
            QuickstartVariant("l1", 8, 4, True, train_seed=9),
            QuickstartVariant(proprio=True, learning_rate=5e-4, ema=True, train_seed=12),
            QuickstartVariant("l1", 8, 4, True, batch_size=16),
            QuickstartVariant(image_aug=True, batch_size=64, learning_rate=2e-3, train_seed=1)]


def test_a_name_says_which_variant() -> None:
    """Different configurations get different names (what the runner's registry of named variants relies on)."""
    assert len({v.name for v in DISTINCT}) == len(set(DISTINCT)) == len(DISTINCT)


def test_bad_names_and_settings_say_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="execute_steps"):
        QuickstartVariant("l1", 4, 5)
    with pytest.raises(ValueError, match="unknown action head"):
        QuickstartVariant("diffusion")
    with pytest.raises(ValueError, match="learning-rate schedule"):
        QuickstartVariant(lr_schedule="linear")
    with pytest.raises(ValueError, match="peak learning rate must be > 0"):
        QuickstartVariant(learning_rate=-1e-3)
    with pytest.raises(ValueError, match="batch must divide the recipe's 3200 warm-up samples"):
        QuickstartVariant(batch_size=24)
    with pytest.raises(ValueError, match="trainer's seed must be >= 0"):
        QuickstartVariant(train_seed=-1)
    with pytest.raises(ValueError, match="only with the flow head"):
        QuickstartVariant("l1", 8, flow_context="prefix")


def test_the_prefix_flow_head_is_a_variant_of_its_own() -> None:
    v = QuickstartVariant("flow", 8, 4, wrist=True, flow_context="prefix")
    assert v.run_name == "metaworld-flow-prefix-k8-wrist" and v.name == "metaworld-flow-prefix-k8-x4-wrist"
    assert v.head_label == "flow (prefix) K=8, execute 4"
    assert v.quickstart_args()[-2:] == ["--flow-context", "prefix"]
    assert v.train_args()[-2:] == ["--vla.flow_context", "prefix"]
    assert QuickstartVariant("flow", 8, 4, wrist=True).run_name == "metaworld-flow-k8-wrist"


def test_bf16_training_is_a_variant_of_its_own_and_its_flag_reaches_the_trainer() -> None:
    """``--bf16``: the trainer's bf16 autocast (fp32 master weights), a run named ``-bf16`` beside the fp32 one."""
    from prismatic.eval.metaworld.quickstart import parse_args

    v = QuickstartVariant("tokens-parallel", 8, 4, wrist=True, bf16=True)
    assert v.run_name == "metaworld-tokens-parallel-k8-wrist-bf16" and v.name.endswith("-x4-wrist-bf16")
    assert v.train_args()[-2:] == ["--vla.enable_mixed_precision_training", "true"]
    assert "--vla.enable_mixed_precision_training" not in QuickstartVariant("tokens-parallel", 8, 4).train_args()
    assert parse_args(["--bf16"]).variant == v  # the default's head, chunk and cameras, in bf16
    assert parse_args(v.quickstart_args()).variant == v


def test_a_finished_run_is_reused_only_for_the_training_steps_it_was_trained_for(tmp_path) -> None:
    """The steps a command asks for (its last ``--vla.max_steps``, else the recipe's 2,500) against the finished
    run's: the MT10 run of 4,000 steps is not silently reused by a call that asks for the default."""
    from prismatic.eval.metaworld.training import VLA_TYPE, requested_steps, train_vla

    assert requested_steps(["--vla.type", VLA_TYPE], VLA_TYPE) == 2500
    assert requested_steps(["--vla.max_steps", "1000", "--vla.max_steps", "4000"], VLA_TYPE) == 4000
    variant = QuickstartVariant("tokens-parallel", 8, 4, wrist=True, bf16=True)
    run = tmp_path / "runs" / variant.run_name
    (run / "hf").mkdir(parents=True)
    (run / "hf" / "config.json").write_text("{}")
    (run / "run_config.json").write_text(json.dumps({"vla": {"max_steps": 4000}}))
    (run / "metrics.jsonl").write_text(json.dumps({"step": 1, "step_time": 60.0}) + "\n")
    assert train_vla(tmp_path / "data", tmp_path / "runs", 4000, variant) == (run, 1.0, None, "reused")
    with pytest.raises(ValueError, match="4000 training steps, not the 2500 asked for"):
        train_vla(tmp_path / "data", tmp_path / "runs", None, variant)
