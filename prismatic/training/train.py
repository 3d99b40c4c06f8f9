"""Train a VLA: pretraining on an OXE mixture, full fine-tuning or LoRA, all through FSDP2, resumable exactly.

The command line is ``vla_scripts/train.py`` (``torchrun --nproc_per_node N vla_scripts/train.py --vla.type ...``);
this module is the run from top to bottom: start-up (model shards, data stream), the loop (accumulate, clip, step,
average the weights if asked, log, save) and the end (export: the average when there is one).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import torch
from torch.utils.data import DataLoader

from prismatic.conf.vla import VLAConfig
from prismatic.models.action_heads import PARALLEL_HEADS
from prismatic.training import distributed, resharding
from prismatic.training.checkpointing import CheckpointManager
from prismatic.training.distributed import DistributedContext
from prismatic.training.ema import EMA_KEY, WeightEMA
from prismatic.training.fast_setup import prepare_fast_tokenizer
from prismatic.training.fsdp import FSDPStrategy
from prismatic.training.metrics import ActionMetrics, MetricsLogger
from prismatic.training.model_init import build_quantized_model, build_sharded_model
from prismatic.training.optim import build_optimizer, build_scheduler
from prismatic.training.prefetch import BatchPrefetcher
from prismatic.training.runs import check_resume_compatible, export_run, save_run_config, training_policy_settings
from prismatic.training.stages import count_parameters
from prismatic.util.cpu import cpu_bf16_report
from prismatic.util.progress import progress_bar
from prismatic.vla.datasets import IGNORE_INDEX, PaddedCollatorForActionPrediction, RLDSBatchTransform, RLDSDataset
from prismatic.vla.datasets.pipeline.dataset import recorded_frame_sizes
from prismatic.vla.datasets.statistics_file import save_dataset_statistics

_log = logging.getLogger("train")


@dataclass
class TrainConfig:
    vla: VLAConfig = field(default_factory=lambda: VLAConfig.named("tiny+mx-tiny-bridge"))
    data_root_dir: Path = Path("datasets/open-x-embodiment")
    run_root_dir: Path = Path("runs")
    run_id: str | None = None
    #: a VLA directory in the released HF layout (ours or openvla/openvla-7b) to start from
    pretrained_checkpoint: Path | None = None
    #: a Prismatic VLM checkpoint (prismatic-vlms layout) to start the VLA from (projector + LLM [+ vision])
    pretrained_vlm: Path | None = None
    tokenizer_path: str | None = None
    #: modules (dotted names or .py paths) that register user datasets / mixtures
    dataset_modules: list[str] = field(default_factory=list)
    resume: bool = False
    #: tf.data threads for reading, trajectory and frame transforms (each; split across datasets by weight)
    data_threads: int = 8
    #: torch intra-op threads on the CPU (default: the cores this rank has, i.e. the machine's cores / the ranks on
    #: it; scripts/bench_train.py --quickstart measured it against half of them)
    torch_threads: int | None = None
    #: wrap the model with FSDP2 in a one-process CPU run too (by default it trains the plain module there, to the
    #: same losses, faster: training/fsdp.py); for reproducing the sharded path on one process
    single_process_fsdp: bool = False
    #: mixed precision on a CPU without bf16 units too (by default such a CPU trains in fp32, with a warning: there
    #: bf16 is emulated and several times slower; training/cpu_attention.py)
    force_cpu_bf16: bool = False
    save_interval: int = 2500
    #: end this call after this step (checkpointed; the schedule still spans max_steps): a run split across calls,
    #: or the first steps of a run measured (scripts/bench_train.py --curves); --resume continues it
    stop_after_step: int | None = None
    keep_last_checkpoints: int = 2
    export_at_end: bool = True
    #: dtype of the exported model (the release ships bf16)
    export_dtype: str = "bf16"
    seed: int = 7
    wandb: bool = True
    wandb_project: str = "openvla"
    wandb_entity: str | None = None


def cpu_threads_per_rank() -> int:
    """The cores this process may use divided by the ranks on this machine (torchrun's ``LOCAL_WORLD_SIZE``), so
    that ranks never oversubscribe the cores (OpenMP threads fighting over a core made steps 10x slower); at most
    ``OMP_NUM_THREADS`` when that is set, the share a caller gave the process (the Meta-World experiment runner
    gives each of its parallel quick starts one; torchrun sets 1 for several ranks unless it is set)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    share = max(1, cores // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1"))))
    cap = os.environ.get("OMP_NUM_THREADS", "").strip()
    return max(1, min(share, int(cap))) if cap.isdigit() and int(cap) > 0 else share


def mixed_precision(vla: VLAConfig, cfg: TrainConfig, ctx: DistributedContext) -> bool:
    """Whether the run trains in bf16 mixed precision: as the recipe says, except on a CPU without bf16 units, which
    trains in fp32 (unless ``--force_cpu_bf16``)."""
    if not vla.enable_mixed_precision_training or ctx.device.type != "cpu" or cfg.force_cpu_bf16:
        return vla.enable_mixed_precision_training
    fast, line = cpu_bf16_report()
    if not fast and ctx.is_main:
        _log.warning("%s: training in fp32 instead of the recipe's bf16 mixed precision (--force_cpu_bf16 true to "
                     "keep bf16)", line)
    return fast


def step_seed(seed: int, step: int, rank: int) -> int:
    """The torch seed of optimizer step ``step`` (0-based) on ``rank``: distinct for every (seed, step, rank)."""
    return (seed * 1_000_003 + step) * 4099 + rank


def gradient_accumulation(vla: VLAConfig, world_size: int) -> int:
    """Global batch = per-device batch x world size x accumulation steps (an error names what to pass if none fits)."""
    return resharding.batch_split(vla.global_batch_size, vla.per_device_batch_size, world_size)


def optimizer_step(model: torch.nn.Module, optimizer: torch.optim.Optimizer, micro_batches: Sequence[dict[str, Any]],
                   metrics: ActionMetrics, strategy: FSDPStrategy, device: torch.device, max_grad_norm: float,
                   world_size: int) -> torch.Tensor:
    """One optimizer step over ``micro_batches``; returns the gradient norm before clipping.

    The loss is the sum of token cross-entropies over all micro-batches of all ranks divided by their total number
    of supervised tokens, so any split of the same samples into ranks and micro-batches gives the same gradient as
    one big batch. (FSDP averages gradients over ranks, hence the ``world_size`` factor.)
    """
    supervised = torch.stack([(b["labels"] != IGNORE_INDEX).sum() for b in micro_batches]).sum().to(device).double()
    if world_size > 1:
        torch.distributed.all_reduce(supervised)
    per_rank = (supervised / world_size).float()
    for i, batch in enumerate(micro_batches):
        with strategy.no_gradient_sync(model, enabled=i < len(micro_batches) - 1):
            # asynchronous host-to-device copies (from pinned memory on CUDA: see micro_batch_stream)
            inputs = {k: batch[k].to(device, non_blocking=True) for k in ("input_ids", "attention_mask",
                                                                            "pixel_values", "labels", "actions",
                                                                            "proprio") if k in batch}
            with strategy.autocast(model, device):
                out = model(**inputs, num_items_in_batch=per_rank)
            out.loss.backward()
        if out.action_outputs is not None:  # a parallel head
            metrics.add_parallel(out.action_outputs, out.action_labels, batch["dataset_ids"], out.loss.detach() * per_rank)
        else:
            metrics.add(out.logits, out.labels, batch["dataset_ids"], loss_sum=out.loss.detach() * per_rank)
    grad_norm = torch.nn.utils.clip_grad_norm_([p for p in model.parameters() if p.requires_grad], max_grad_norm)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return grad_norm.full_tensor() if hasattr(grad_norm, "full_tensor") else grad_norm


def check_proprio_dim(statistics: dict[str, Any], proprio_dim: int) -> None:
    """Every dataset of the mixture has the ``proprio_dim``-D state the model's state token expects."""
    if not proprio_dim:
        return
    dims = {name: len(s.get("proprio", {}).get("mean", ())) for name, s in statistics.items()}
    wrong = {name: d for name, d in dims.items() if d != proprio_dim}
    if wrong:
        raise ValueError(f"--vla.proprio_dim {proprio_dim}, but these datasets' proprio has other sizes: {wrong}; "
                         f"set --vla.proprio_dim to theirs (or 0 for no state input), or fix the datasets' "
                         f"state_obs_keys")


def build_dataset(cfg: TrainConfig, vla: VLAConfig, action_tokenizer: Any, processor: Any, image_size: int,
                  ctx: DistributedContext) -> RLDSDataset:
    """This rank's data stream. Rank 0 goes first, so on a cache miss only it computes the statistics (hours on a
    large mixture); the other ranks wait for it (:func:`distributed.main_first`: not under NCCL's timeout) and then
    read its cache."""

    placeholder = processor.tokenizer.pad_token_id if vla.action_head in PARALLEL_HEADS else None
    transform = RLDSBatchTransform(action_tokenizer, processor.tokenizer, processor.image_processor.transform,
                                   image_keys=[f"image_{v}" for v in vla.camera_views], placeholder_id=placeholder,
                                   use_proprio=vla.proprio_dim > 0)
    with distributed.main_first("its dataset statistics"):
        dataset = data_stream(cfg, vla, transform, image_size)
    return dataset


def data_stream(cfg: TrainConfig, vla: VLAConfig, transform: Any, image_size: int, **overrides: Any) -> RLDSDataset:
    """The run's RLDS stream through ``transform`` (raw samples when None); ``overrides`` for the FAST fit's."""
    settings = {"shuffle_buffer_size": vla.shuffle_buffer_size, "traj_read_threads": cfg.data_threads,
                "traj_transform_threads": cfg.data_threads, "frame_transform_threads": cfg.data_threads,
                "prefetch": max(2, cfg.data_threads), **overrides}
    return RLDSDataset(cfg.data_root_dir, vla.data_mix, transform, camera_views=tuple(vla.camera_views),
                       future_action_window_size=vla.action_chunk - 1, resize_resolution=(image_size, image_size),
                       train=True, image_aug=vla.image_aug, seed=cfg.seed, dataset_modules=cfg.dataset_modules,
                       **settings)


def set_fast_tokenizer(cfg: TrainConfig, vla: VLAConfig, model: Any, run_dir: Path, ctx: DistributedContext) -> None:
    """The fast head's tokenizer (:mod:`prismatic.training.fast_setup`), put into the model's config (from where
    ``model.action_tokenizer`` builds the FAST ids)."""
    image_size = model.config.image_sizes[0]

    def stream() -> RLDSDataset:  # rank 0 alone reads it, so it reads every rank's share
        return data_stream(cfg, vla, None, image_size, rank=0, world_size=1,
                           shuffle_buffer_size=min(vla.shuffle_buffer_size, 4 * vla.fast_fit_chunks))

    ids = prepare_fast_tokenizer(vla, run_dir, cfg.resume, model.base_vocab_size, model.config.fast_tokenizer,
                                 stream, ctx.is_main)
    model.config.fast_tokenizer = ids.to_dict()


def micro_batch_stream(dataset: RLDSDataset, vla: VLAConfig, processor: Any, metrics: ActionMetrics,
                       device: torch.device) -> BatchPrefetcher:
    """Collated micro-batches. On CUDA they are made on a background thread (the per-sample transforms, tokenizing
    and collating) and pinned, so the GPU does not wait for them and their copies are asynchronous; on the CPU, on
    this thread, as before (the same batches either way: tests/training/test_prefetch*.py)."""
    collator = PaddedCollatorForActionPrediction(processor.tokenizer.model_max_length, processor.tokenizer.pad_token_id)

    def batches() -> Iterator[dict[str, Any]]:
        for batch in DataLoader(dataset, batch_size=vla.per_device_batch_size, collate_fn=collator, num_workers=0):
            batch["dataset_ids"] = metrics.dataset_ids(batch["dataset_names"])
            yield batch

    cuda = device.type == "cuda"
    return BatchPrefetcher(batches, dataset, pin=cuda, threaded=cuda)


def train(cfg: TrainConfig) -> Path:
    ctx = distributed.init_distributed()
    if ctx.device.type == "cpu":
        torch.set_num_threads(cfg.torch_threads or cpu_threads_per_rank())
    vla = cfg.vla
    run_id = cfg.run_id or f"{vla.vla_id}+{vla.stage}+x{cfg.seed}"
    run_dir = cfg.run_root_dir / run_id
    ckpts = CheckpointManager(run_dir, cfg.keep_last_checkpoints)
    if cfg.resume:
        check_resume_compatible(run_dir, cfg)
        if ckpts.latest() is None:
            raise FileNotFoundError(f"--resume: {run_dir} has no complete checkpoint under checkpoints/")
        # before any model or data work; another world size reshards and re-deals the data (training/resharding.py)
        saved_world_size = resharding.check_resumable(ckpts.latest(), ctx.world_size)["world_size"]
    elif ckpts.latest() is not None:
        raise FileExistsError(f"{run_dir} already has checkpoints: pass --resume to continue it or choose a new --run_id")
    accumulation = gradient_accumulation(vla, ctx.world_size)
    if ctx.world_size != vla.expected_world_size and ctx.is_main:
        _log.warning("world size %d differs from the experiment's %d; accumulating %d micro-batches per step",
                     ctx.world_size, vla.expected_world_size, accumulation)

    # === Start-up: the model's shards on every rank, the data stream of this rank ===
    torch.manual_seed(cfg.seed)
    strategy = FSDPStrategy(vla.train_strategy, mixed_precision(vla, cfg, ctx), vla.reduce_in_full_precision,
                            vla.enable_gradient_checkpointing, fsdp_at_world_size_1=cfg.single_process_fsdp)
    if vla.quantize_4bit:  # one GPU, not sharded: FSDP would turn the 4-bit weights into DTensors gathered every step
        model, processor = build_quantized_model(vla, cfg.pretrained_checkpoint, ctx.world_size, ctx.device)
    else:
        pretrained = {"vision_weights": vla.vision_weights, "llm_weights": vla.llm_weights,
                      "pretrained_vlm": cfg.pretrained_vlm}
        model, processor, _ = build_sharded_model(
            vla, cfg.pretrained_checkpoint, cfg.tokenizer_path, lambda m: strategy.shard(m, ctx.device, ctx.world_size),
            ctx.device, ctx.is_main, pretrained)
    vla_model = model.get_base_model() if hasattr(model, "get_base_model") else model
    if vla.action_head == "fast":
        set_fast_tokenizer(cfg, vla, vla_model, run_dir, ctx)
    dataset = build_dataset(cfg, vla, vla_model.action_tokenizer, processor, vla_model.config.image_sizes[0], ctx)
    check_proprio_dim(dataset.dataset_statistics, vla.proprio_dim)
    # what the checkpoint needs to act (crop, chunk, execute steps, ...): checked on every rank, before any step
    policy_settings = training_policy_settings(vla, vla_model.config.image_sizes[0], list(dataset.dataset_statistics),
                                               recorded_frame_sizes(vla.data_mix, cfg.data_root_dir, vla.camera_views))
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        history = resharding.read_history(run_dir) if cfg.resume else []
        save_run_config(run_dir, cfg)
        save_dataset_statistics(dataset.dataset_statistics, run_dir)
        policy_settings.save(run_dir)
    distributed.barrier()
    n_total, n_trainable = count_parameters(model)
    model.train()
    optimizer = build_optimizer(model, vla.learning_rate, vla.weight_decay)
    steps_per_epoch = math.ceil(len(dataset) / vla.global_batch_size)
    max_steps = vla.max_steps if vla.max_steps is not None else vla.epochs * steps_per_epoch
    scheduler = build_scheduler(optimizer, vla.lr_schedule, vla.warmup_steps, max_steps)
    metrics = ActionMetrics(list(dataset.dataset_statistics), vla_model.action_tokenizer, ctx.device, vla.action_chunk)
    ema = WeightEMA(model, vla.ema_decay) if vla.ema_decay is not None else None
    extra_state = {EMA_KEY: ema.state_dict()} if ema is not None else None

    step = 0
    if cfg.resume:
        ckpts.remove_partial()
        trainer_state, rank_state = CheckpointManager.load(ckpts.latest(), model, optimizer, ctx.device, extra_state)
        scheduler.load_state_dict(trainer_state["scheduler"])
        resharding.restore_data_stream(dataset, trainer_state, rank_state, cfg.seed, ctx.rank)
        step = trainer_state["step"]
        if ctx.is_main:
            resharding.record_resume(run_dir, history, step, saved_world_size, ctx.world_size, accumulation)
    logger = MetricsLogger(run_dir, dataclasses.asdict(cfg), cfg.wandb, cfg.wandb_project, cfg.wandb_entity, run_id,
                           ctx.is_main, cfg.resume)
    logger.truncate_after(step)
    if ctx.is_main:
        _log.info("%s: %d params, %d trainable; %d steps of %d (%d ranks x %d x %d accumulation)", run_id, n_total,
                  n_trainable, max_steps, vla.global_batch_size, ctx.world_size, vla.per_device_batch_size, accumulation)

    # LoRA on a released checkpoint saves only what it trains; the frozen base is re-read from that checkpoint.
    adapters_only = vla.stage == "lora" and cfg.pretrained_checkpoint is not None
    batches = micro_batch_stream(dataset, vla, processor, metrics, ctx.device)
    recent_accuracy: deque[float] = deque(maxlen=vla.accuracy_window)
    # a bar on a terminal; in a log file or pipe, a status line every 30 s ($PRISMATIC_PROGRESS_INTERVAL)
    progress = progress_bar(total=max_steps, initial=step, desc=run_id, disable=not ctx.is_main)

    # === The loop: accumulate micro-batches, clip, step, log, save ===
    last_step = max_steps if cfg.stop_after_step is None else min(max_steps, cfg.stop_after_step)
    reached = False
    while step < last_step:
        t0 = time.perf_counter()
        micro_batches = [next(batches) for _ in range(accumulation)]
        # the step's random draws (the flow head's noise and times) depend only on (seed, step, rank), so a resumed
        # run draws what the uninterrupted one would have; seeded after the batches, whose first fetch in a process
        # draws the DataLoader's base seed
        torch.manual_seed(step_seed(cfg.seed, step, ctx.rank))
        grad_norm = optimizer_step(model, optimizer, micro_batches, metrics, strategy, ctx.device, vla.max_grad_norm,
                                   ctx.world_size)
        scheduler.step()
        step += 1
        if ema is not None:
            ema.update(step)

        row = metrics.reduce()  # one collective, one host sync
        step_time = time.perf_counter() - t0
        row.update(step=step, lr=scheduler.get_last_lr()[0], grad_norm=float(grad_norm), step_time=step_time,
                   samples_per_sec=row["samples"] / step_time, epoch=step / steps_per_epoch)
        logger.log(row)
        progress.set_postfix(loss=f"{row['loss']:.4f}", acc=f"{row.get('action_accuracy', 0):.3f}", refresh=False)
        progress.update(1)  # after the postfix, so a line written now shows this step's loss
        recent_accuracy.append(row.get("action_accuracy", 0.0))

        reached = (vla.target_action_accuracy is not None and len(recent_accuracy) == recent_accuracy.maxlen
                   and sum(recent_accuracy) / len(recent_accuracy) >= vla.target_action_accuracy)
        if step % cfg.save_interval == 0 or step == last_step or reached:
            with batches.consumed_position():  # the stream as of the batches trained on, not those read ahead
                position = resharding.global_data_position(dataset, ctx.device).to_json()  # collective
                ckpts.save(step, model, optimizer,
                           {"scheduler": scheduler.state_dict(), "stage": vla.stage, "ema_decay": vla.ema_decay,
                            resharding.DATA_POSITION: position},
                           {"data": dataset.state_dict()}, ctx.device, trainable_only=adapters_only, extra=extra_state)
        if reached:
            if ctx.is_main:
                _log.info("action accuracy %.3f >= %.3f at step %d: stopping", recent_accuracy[-1],
                          vla.target_action_accuracy, step)
            break
    batches.close()
    progress.close()
    logger.close()

    if cfg.export_at_end and ctx.is_main and (step >= max_steps or reached):  # not a run stopped part-way
        export_run(run_dir, run_dir / "hf", overwrite=True, dtype=cfg.export_dtype)
    distributed.barrier()
    distributed.shutdown()
    return run_dir
