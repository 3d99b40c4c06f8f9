"""Named configurations of the Meta-World quick start: action head x chunking x model inputs.

A :class:`QuickstartVariant` is what the quick start (:mod:`prismatic.eval.metaworld.quickstart`) is asked to
train and evaluate (``--head``, ``--action-chunk``, ``--execute-steps``, ``--wrist``, ``--proprio``, ...), and what
the experiment runner (``scripts/run_metaworld_experiments.py``) runs on several seeds, looking the names users type
up in its registry of named variants. It owns the names of what a run leaves on disk,
so that variants sharing one output folder (the same demonstrations, the same held-out goals) never overwrite
each other:

- the training run ``runs/<run_name>``: ``metaworld`` for the first release's configuration (tokens head, K=1,
  the third-person camera only), else ``metaworld-<head>-k<K>``, then ``-wrist`` / ``-proprio`` for the inputs
  (``metaworld-l1-k8-wrist-proprio``), then ``-aug`` for training with SPEC §5's image augmentation (evaluated on
  the centre crop), then ``-lr<peak>`` for a peak learning rate other than the recipe's 1e-3 (``-lr0.0005``), then
  ``-constant-lr`` for the paper's constant learning rate instead of the recipe's cosine decay, then ``-ema`` for a
  run that keeps a moving average of its weights (decay :data:`EMA_DECAY`) and is evaluated on it.
  ``execute_steps`` is an evaluation setting, so it is not in the run name: variants that differ only there share
  one trained model;
- the results ``results_<name>.json``, where ``name`` is the run name with ``-x<E>`` after ``-k<K>`` when only the
  first ``E < K`` actions of each chunk are executed (``metaworld-l1-k8-x4-wrist-proprio``).

A name is written from a variant, never read back: the runner keeps its named variants as instances of this class.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from prismatic.models.action_heads import FLOW_CONTEXTS, HEADS

#: Meta-World's proprioceptive state: hand xyz and gripper opening (``observation/state``, the env's ``proprio``).
PROPRIO_DIM = 4
PREFIX = "metaworld"

#: Learning-rate schedules a variant may train with: the recipe's (``tiny+mx-metaworld``: 100 warm-up steps, cosine
#: decay to 0) and, after the same warm-up, the paper's constant rate, named ``-constant-lr``.
SCHEDULES = {"cosine": None, "constant": "constant"}
#: The decay of a ``-ema`` variant's moving average of the weights (prismatic.training.ema): a horizon of about
#: 1,000 of the recipe's 2,500 steps, so the average spans the second half of the cosine decay rather than only its
#: last, nearly still steps (written down with the validation rule in docs/results.md before any run).
EMA_DECAY = 0.999
#: The recipe's batch, steps and warm-up steps (``tiny+mx-metaworld``; a test keeps them equal to the registry's). A
#: variant with another batch trains on as many samples: steps and warm-up scale by ``RECIPE_BATCH / batch``.
RECIPE_BATCH, RECIPE_STEPS, RECIPE_WARMUP = 32, 2500, 100
WARMUP_SAMPLES = RECIPE_BATCH * RECIPE_WARMUP  # a batch that divides it divides the steps' samples too (25 times it)


@dataclass(frozen=True)
class QuickstartVariant:
    """One quick-start configuration. ``execute_steps``: actions of each K-chunk executed open-loop before the
    policy is queried again (``None``: all K). ``lr_schedule``: ``cosine`` (the recipe's) or ``constant``.
    ``image_aug``: train with SPEC §5's augmentation (random 90 %-area crops, colour jitter) and evaluate on the
    centre crop of the same area, as the release does for its augmented fine-tunes. ``ema``: train keeping a
    moving average of the weights (decay :data:`EMA_DECAY`) and evaluate the average. ``learning_rate``: the peak
    learning rate (``None``: the recipe's, ``tiny+mx-metaworld``'s 1e-3). ``train_seed``: the trainer's ``--seed``
    (the weights' initialization and the data stream's shuffle; ``None``: the trainer's default, 7), named ``-ts<N>``,
    so that several trainings of one recipe on the same demonstrations are runs of their own. ``batch_size``: the
    training batch (``None``: the recipe's 32), named ``-b<N>``, on the recipe's number of samples (steps and warm-up
    steps scaled to match). ``bf16``: train under bf16 autocast with fp32 master weights (attention in fp32 on the
    CPU), named ``-bf16``; the export and evaluation stay fp32."""

    head: str = "tokens"
    chunk: int = 1
    execute_steps: Optional[int] = None
    wrist: bool = False
    proprio: bool = False
    lr_schedule: str = "cosine"
    image_aug: bool = False
    ema: bool = False
    learning_rate: Optional[float] = None
    train_seed: Optional[int] = None
    batch_size: Optional[int] = None
    #: the flow head's conditioning (prismatic.models.action_heads.FLOW_CONTEXTS); ``prefix`` is named ``-prefix``
    flow_context: str = "slots"
    bf16: bool = False

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            raise ValueError(f"unknown action head {self.head!r}; use one of {HEADS}")
        if self.flow_context not in FLOW_CONTEXTS or (self.flow_context != "slots" and self.head != "flow"):
            raise ValueError(f"flow_context {self.flow_context!r}: one of {FLOW_CONTEXTS}, and other than 'slots' "
                             f"only with the flow head")
        if self.chunk < 1:
            raise ValueError(f"the action chunk must be >= 1, got {self.chunk}")
        if self.execute_steps is not None and not 1 <= self.execute_steps <= self.chunk:
            raise ValueError(f"execute_steps must be between 1 and the chunk ({self.chunk}), got {self.execute_steps}")
        if self.lr_schedule not in SCHEDULES:
            raise ValueError(f"unknown learning-rate schedule {self.lr_schedule!r}; use one of {list(SCHEDULES)}")
        if self.learning_rate is not None and not self.learning_rate > 0:
            raise ValueError(f"the peak learning rate must be > 0, got {self.learning_rate}")
        if self.batch_size is not None and not (self.batch_size > 0 and WARMUP_SAMPLES % self.batch_size == 0):
            raise ValueError(f"the batch must divide the recipe's {WARMUP_SAMPLES} warm-up samples "
                             f"(so the steps scale exactly), got {self.batch_size}")
        if self.train_seed is not None and self.train_seed < 0:
            raise ValueError(f"the trainer's seed must be >= 0, got {self.train_seed}")
        if self.execute_steps == self.chunk:  # all of each chunk: the default, one name for both spellings
            object.__setattr__(self, "execute_steps", None)
        if self.batch_size == RECIPE_BATCH:  # the recipe's batch: likewise
            object.__setattr__(self, "batch_size", None)

    @property
    def _head_part(self) -> str:
        if (self.head, self.chunk) == ("tokens", 1):
            return ""
        context = f"-{self.flow_context}" if self.flow_context != "slots" else ""
        return f"-{self.head}{context}-k{self.chunk}"

    @property
    def _peak_text(self) -> str:
        """The peak learning rate as names and command lines spell it (``0.0005``); empty for the recipe's."""
        return f"{self.learning_rate:g}" if self.learning_rate else ""

    @property
    def _inputs_part(self) -> str:
        return (("-wrist" if self.wrist else "") + ("-proprio" if self.proprio else "")
                + ("-aug" if self.image_aug else "")
                + (f"-b{self.batch_size}" if self.batch_size is not None else "")
                + (f"-lr{self._peak_text}" if self._peak_text else "")
                + ("-constant-lr" if self.lr_schedule == "constant" else "")
                + ("-ema" if self.ema else "")
                + ("-bf16" if self.bf16 else "")
                + (f"-ts{self.train_seed}" if self.train_seed is not None else ""))

    @property
    def run_name(self) -> str:
        """The training run's folder under ``runs/`` (the same for every ``execute_steps``)."""
        return PREFIX + self._head_part + self._inputs_part

    @property
    def name(self) -> str:
        """The variant's name: its results file is ``results_<name>.json``."""
        execute = f"-x{self.execute_steps}" if self.execute_steps is not None else ""
        return PREFIX + self._head_part + execute + self._inputs_part

    @property
    def is_first_release(self) -> bool:
        """The first release's configuration, which keeps that release's output paths."""
        return self.name == PREFIX

    @property
    def inputs(self) -> list[str]:
        """What the model sees besides the instruction: ``primary``, then ``wrist`` and / or ``proprio``."""
        return ["primary"] + (["wrist"] if self.wrist else []) + (["proprio"] if self.proprio else [])

    @property
    def head_label(self) -> str:
        """``tokens K=1`` / ``l1 K=8, execute 4``: for tables."""
        execute = f", execute {self.execute_steps}" if self.execute_steps is not None else ""
        schedule = ", constant lr" if self.lr_schedule == "constant" else ""
        aug = ", image aug" if self.image_aug else ""
        batch = f", batch {self.batch_size}" if self.batch_size is not None else ""
        peak = f", peak lr {self._peak_text}" if self._peak_text else ""
        ema = f", EMA {EMA_DECAY}" if self.ema else ""
        seed = f", trainer seed {self.train_seed}" if self.train_seed is not None else ""
        head = f"{self.head} ({self.flow_context})" if self.flow_context != "slots" else self.head
        return f"{head} K={self.chunk}{execute}{aug}{batch}{peak}{schedule}{ema}{seed}"

    @property
    def inputs_label(self) -> str:
        """``third-person`` / ``+wrist`` / ``+wrist +proprio``: for tables."""
        extra = self.inputs[1:]
        return " ".join(f"+{i}" for i in extra) if extra else "third-person"

    def quickstart_args(self) -> list[str]:
        """The quick start's command-line flags that select this variant, every field spelled out (so that a
        change of the quick start's defaults never changes what a name runs)."""
        args = ["--head", self.head, "--action-chunk", str(self.chunk),
                "--execute-steps", str(self.execute_steps or self.chunk)]
        args += ["--wrist" if self.wrist else "--no-wrist", "--proprio" if self.proprio else "--no-proprio"]
        args += ["--image-aug"] if self.image_aug else []
        args += ["--ema"] if self.ema else []
        args += ["--learning-rate", self._peak_text] if self._peak_text else []
        args += ["--train-seed", str(self.train_seed)] if self.train_seed is not None else []
        args += ["--batch-size", str(self.batch_size)] if self.batch_size is not None else []
        args += ["--flow-context", self.flow_context] if self.flow_context != "slots" else []
        args += ["--bf16"] if self.bf16 else []
        return args + (["--lr-schedule", self.lr_schedule] if self.lr_schedule != "cosine" else [])

    def train_args(self) -> list[str]:
        """The trainer's command-line flags (``vla_scripts/train.py``'s) of this variant (head, chunk and execute steps, cameras, state size,
        recipe changes)."""
        args = ["--vla.action_head", self.head, "--vla.action_chunk", str(self.chunk),
                # saved in the checkpoint's policy settings, so every consumer executes as many per query
                "--vla.execute_steps", str(self.execute_steps or self.chunk)]
        if self.wrist:
            args += ["--vla.camera_views", "[primary, wrist]"]
        if self.proprio:
            args += ["--vla.proprio_dim", str(PROPRIO_DIM)]
        if self.image_aug:
            args += ["--vla.image_aug", "true"]
        if SCHEDULES[self.lr_schedule]:
            args += ["--vla.lr_schedule", SCHEDULES[self.lr_schedule]]
        if self.ema:
            args += ["--vla.ema_decay", str(EMA_DECAY)]
        if self._peak_text:
            args += ["--vla.learning_rate", self._peak_text]
        if self.train_seed is not None:
            args += ["--seed", str(self.train_seed)]
        if self.flow_context != "slots":
            args += ["--vla.flow_context", self.flow_context]
        if self.bf16:
            args += ["--vla.enable_mixed_precision_training", "true"]
        if self.batch_size is not None:
            batch = str(self.batch_size)
            args += ["--vla.global_batch_size", batch, "--vla.per_device_batch_size", batch,
                     "--vla.max_steps", str(RECIPE_STEPS * RECIPE_BATCH // self.batch_size),
                     "--vla.warmup_steps", str(WARMUP_SAMPLES // self.batch_size)]
        return args


#: The quick start's default, chosen on validation seed 102 over trainer seeds 8-10 by the rule docs/results.md wrote
#: down before the runs: the parallel token head on 8-step chunks, 4 executed per query, with the wrist camera (98 /
#: 92 / 100 %, against 50 / 87 / 82 % for the previous default, the l1 head of ``QuickstartVariant("l1", 8, 4,
#: wrist=True)``); the first release's token head, third-person only, is ``QuickstartVariant()``.
QUICKSTART_DEFAULT = QuickstartVariant("tokens-parallel", 8, 4, wrist=True)
