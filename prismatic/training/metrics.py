"""Training metrics: loss, action-token accuracy and L1 of decoded actions (SPEC §1), overall and per dataset,
and the sinks they go to (a JSONL file in the run directory, wandb).

Every rank reduces the same tensor. :class:`ActionMetrics` keeps, on the device, one row of sums per dataset of the
mixture (the key set is fixed at start, whichever datasets a rank happens to see) plus one row for all of them; an
optimizer step adds its micro-batches into it and :meth:`ActionMetrics.reduce` all-reduces the rows once and reads
them to the host once. Means are ratios of global sums, so a dataset's accuracy weighs each rank and micro-batch by
how many of its action tokens that rank saw, and a dataset absent from a whole step is left out of that step's log.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.distributed as dist

from prismatic.vla.action_tokenizer import ActionTokenizer
from prismatic.vla.datasets.datasets import IGNORE_INDEX
from prismatic.vla.fast_tokenizer import FastActionIds

#: the columns of one row of sums (then, for chunks of K > 1 actions, the L1 sum of each chunk step); l1_count is
#: the number of action elements in l1_sum (the action tokens, except for FAST, whose ids each stand for several)
COLUMNS = ("loss_sum", "supervised", "action_tokens", "correct", "l1_sum", "samples", "l1_count")


class ActionMetrics:
    """Sums of one optimizer step's metrics, per dataset, on the device; reduced across ranks in one collective."""

    def __init__(self, dataset_names: Sequence[str], action_tokenizer: ActionTokenizer, device: torch.device,
                 action_chunk: int = 1) -> None:
        self.names = sorted(set(dataset_names))
        self.index = {name: i for i, name in enumerate(self.names)}
        self.tok = action_tokenizer
        self.chunk = action_chunk
        self.fast = isinstance(action_tokenizer, FastActionIds)
        if not self.fast:
            self.centers = torch.as_tensor(action_tokenizer.bin_centers, dtype=torch.float64, device=device)
        steps = action_chunk if action_chunk > 1 else 0
        self.sums = torch.zeros(len(self.names) + 1, len(COLUMNS) + steps, dtype=torch.float64, device=device)

    def dataset_ids(self, dataset_names: Sequence[str]) -> torch.Tensor:
        """The row of each sample's dataset (a clear error for a dataset that is not in the mixture)."""
        unknown = sorted(set(dataset_names) - set(self.index))
        if unknown:
            raise ValueError(f"batch holds datasets {unknown} that are not in the mixture {self.names}")
        return torch.tensor([self.index[n] for n in dataset_names], dtype=torch.long)

    def _decode(self, ids: torch.Tensor) -> torch.Tensor:
        return self.centers[(self.tok.vocab_size - ids - 1).clamp(0, self.centers.numel() - 1)]

    @torch.no_grad()
    def add(self, logits: torch.Tensor, labels: torch.Tensor, dataset_ids: torch.Tensor,
            loss_sum: torch.Tensor | None = None) -> None:
        """Add one micro-batch: ``logits`` ``[B, L, V]``, ``labels`` ``[B, L]`` (position t predicts label t+1),
        each sample's dataset row, and the micro-batch's summed token cross-entropy (counted in the overall row)."""
        preds = logits[:, :-1].argmax(dim=-1)
        gt = labels[:, 1:]
        mask = (gt > self.tok.action_token_begin_idx) & (gt < self.tok.vocab_size)
        if self.fast:
            l1_sum, l1_count, per_step = self._fast_l1(preds, gt, mask)
        else:
            l1_sum = torch.where(mask, (self._decode(preds) - self._decode(gt)).abs(), 0.0).sum(1)
            l1_count, per_step = mask.sum(1).double(), None
        self._accumulate(dataset_ids, (gt != IGNORE_INDEX).sum(1).double(), mask.sum(1).double(),
                         ((preds == gt) & mask).sum(1).double(), l1_sum, per_step, loss_sum, l1_count)

    def _fast_l1(self, preds: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """FAST: each row's teacher-forced ids at the target's positions and the target's own ids decoded to chunks
        on the host (BPE is a host-side table), their L1 summed over the chunk's ``K x D`` elements."""
        rows_pred, rows_gt = [], []
        for p, g, m in zip(preds.cpu().numpy(), gt.cpu().numpy(), mask.cpu().numpy()):
            rows_pred.append(self.tok.decode_one(p[m])[0])
            rows_gt.append(self.tok.decode_one(g[m])[0])
        err = torch.as_tensor(np.abs(np.stack(rows_pred) - np.stack(rows_gt)), dtype=torch.float64, device=gt.device)
        count = torch.full((gt.shape[0],), float(err[0].numel()), dtype=torch.float64, device=gt.device)
        return err.sum((1, 2)), count, err.sum(2) if self.chunk > 1 else None

    def _accumulate(self, dataset_ids: torch.Tensor, supervised: torch.Tensor, tokens: torch.Tensor,
                    correct: torch.Tensor, l1_sum: torch.Tensor, l1_per_step: torch.Tensor | None,
                    loss_sum: torch.Tensor | None, l1_count: torch.Tensor | None = None) -> None:
        """Add per-sample sums ``[B]`` (and ``[B, K]`` step L1 sums) into their datasets' rows and the total;
        ``l1_count`` (the elements in ``l1_sum``) defaults to ``tokens``."""
        batch = supervised.shape[0]
        zeros = torch.zeros(batch, dtype=torch.float64, device=supervised.device)
        columns = [zeros, supervised, tokens, correct, l1_sum, torch.ones_like(zeros),
                   tokens if l1_count is None else l1_count]
        if self.sums.shape[1] > len(COLUMNS):
            steps = l1_per_step if l1_per_step is not None else zeros[:, None].expand(batch, self.chunk)
            columns += list(steps.double().unbind(1))
        per_sample = torch.stack(columns, dim=1).to(self.sums.device)
        self.sums[:-1].index_add_(0, dataset_ids.to(self.sums.device), per_sample)
        self.sums[-1] += per_sample.sum(0)
        if loss_sum is not None:
            self.sums[-1, 0] += loss_sum.detach().double()

    @torch.no_grad()
    def add_parallel(self, outputs: dict[str, torch.Tensor], action_labels: torch.Tensor, dataset_ids: torch.Tensor,
                     loss_sum: torch.Tensor | None = None) -> None:
        """Add one micro-batch of a parallel head: ``outputs["logits"]`` ``[B, K x D, V]`` (``tokens-parallel``) or
        ``outputs["actions"]`` ``[B, K, D]`` normalized (``l1``: its accuracy is the share of actions that land in
        the target's bin), against the action ids ``action_labels`` ``[B, K x D]`` (no shift)."""
        if "logits" in outputs:
            preds = outputs["logits"].argmax(dim=-1)
            l1 = (self._decode(preds) - self._decode(action_labels)).abs()
        else:
            actions = outputs["actions"].reshape(action_labels.shape).double()
            preds = self._encode(actions)
            l1 = (actions - self._decode(action_labels)).abs()
        batch, n = action_labels.shape
        count = torch.full((batch,), float(n), dtype=torch.float64, device=l1.device)
        per_step = l1.reshape(batch, self.chunk, -1).sum(2) if self.chunk > 1 and n % self.chunk == 0 else None
        self._accumulate(dataset_ids, count, count, (preds == action_labels).sum(1).double(), l1.sum(1), per_step,
                         loss_sum)

    def _encode(self, actions: torch.Tensor) -> torch.Tensor:
        """SPEC §2's encoding on the device: ``V - digitize(clip(a), bins)``."""
        bins = torch.as_tensor(self.tok.bins, dtype=torch.float64, device=actions.device)
        return self.tok.vocab_size - torch.bucketize(actions.clamp(-1, 1), bins, right=True)

    def reduce(self, across_ranks: bool = True) -> dict[str, float]:
        """All-reduce the sums (a collective when ``across_ranks``: every rank calls it), read them to the host
        once, and reset.

        Returns ``loss`` (mean over supervised tokens, when losses were added), ``action_accuracy``, ``l1_loss``,
        ``samples``, ``l1_loss/step_{k}`` for each step of a parallel head's chunk and, for each dataset present in
        the step, ``{name}/action_accuracy``, ``{name}/l1_loss`` and ``{name}/samples``.
        """
        sums = self.sums.clone()
        self.sums.zero_()
        if across_ranks and dist.is_initialized() and dist.get_world_size() > 1:
            dist.all_reduce(sums, op=dist.ReduceOp.SUM)
        table = sums.tolist()  # the one host sync of the step
        loss_sum, supervised, tokens, correct, l1, samples, l1_count = table[-1][:len(COLUMNS)]
        out: dict[str, float] = {"samples": samples}
        if supervised and loss_sum:
            out["loss"] = loss_sum / supervised
        if tokens:
            out.update(action_accuracy=correct / tokens, l1_loss=l1 / l1_count)
            per_step_count = l1_count / self.chunk
            for k, step_sum in enumerate(table[-1][len(COLUMNS):]):
                if step_sum:  # chunks: the L1 of chunk step k (later steps predict further ahead)
                    out[f"l1_loss/step_{k}"] = step_sum / per_step_count
        for name, (_, _, n_tok, n_correct, l1_sum, n_samples, n_l1) in zip(self.names,
                                                                           (r[:len(COLUMNS)] for r in table)):
            if n_tok:
                out[f"{name}/action_accuracy"] = n_correct / n_tok
                out[f"{name}/l1_loss"] = l1_sum / n_l1
                out[f"{name}/samples"] = n_samples
        return out


@torch.no_grad()
def action_metrics(
    logits: torch.Tensor, labels: torch.Tensor, action_tokenizer: ActionTokenizer, dataset_names: Sequence[str] = ()
) -> dict[str, float]:
    """One batch's accuracy and L1 in this process (no collective); per dataset when it holds several."""
    names = list(dataset_names) or ["all"] * logits.shape[0]
    acc = ActionMetrics(names, action_tokenizer, logits.device)
    acc.add(logits, labels, acc.dataset_ids(names))
    out = acc.reduce(across_ranks=False)
    out.pop("samples")
    return {k: v for k, v in out.items() if "/" not in k or len(acc.names) > 1 and not k.endswith("/samples")}


class MetricsLogger:
    """Writes one JSON object per step to ``metrics.jsonl`` and, when enabled, to wandb (on the main rank)."""

    def __init__(self, run_dir: Path, config: dict[str, Any], use_wandb: bool, project: str, entity: str | None,
                 run_id: str, is_main: bool, resume: bool) -> None:
        self.is_main = is_main
        self.path = run_dir / "metrics.jsonl"
        self._wandb = None
        if not is_main:
            return
        if not resume and self.path.exists():
            self.path.unlink()
        if use_wandb and os.environ.get("WANDB_MODE", "").lower() not in ("disabled", "off"):
            import wandb

            # wandb's files go where $WANDB_DIR says (a user's, or a test's temporary folder), else into the run dir:
            # an explicit dir= would override the variable, so it is passed only when the variable is not set
            where = {} if os.environ.get("WANDB_DIR") else {"dir": str(run_dir)}
            self._wandb = wandb.init(project=project, entity=entity, name=run_id, id=run_id, config=config,
                                     resume="allow", **where)

    def truncate_after(self, step: int) -> None:
        """On resume, drop lines past the checkpoint's step (they were logged after the last save)."""
        if not self.is_main or not self.path.exists():
            return
        lines = [ln for ln in self.path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
        self.path.write_text("".join(ln + "\n" for ln in lines))

    def log(self, metrics: dict[str, Any]) -> None:
        if not self.is_main:
            return
        with self.path.open("a") as f:
            f.write(json.dumps(metrics) + "\n")
        if self._wandb is not None:
            self._wandb.log(metrics, step=int(metrics["step"]))

    def close(self) -> None:
        if self._wandb is not None:
            self._wandb.finish()
