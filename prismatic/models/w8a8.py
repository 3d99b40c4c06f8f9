"""w8a8: int8 weights and dynamically quantized int8 inputs for every linear layer, on the CPU.

Each ``nn.Linear`` becomes a :class:`W8A8Linear` around PyTorch's dynamically quantized ``Linear`` (int8 weights per
output channel, the input quantized per tensor from its range on each call, the product on oneDNN's int8 kernels:
AVX512-VNNI / AMX-INT8). No calibration data; it is applied after loading, like a cast.

Two things make it more than ``torch.ao.quantization.quantize_dynamic``:

- **torch.compile sees through it.** Torch's quantized layers hold their packed weights in a TorchScript object that
  dynamo cannot trace, so it compiled nothing around them. Here the product is the custom op
  ``prismatic::w8a8_linear``, which dynamo keeps as one opaque node, so the norms, GELUs, residual adds and attention
  between the products compile and fuse (``predict_action(compile=True)``). Eager calls skip the op's dispatch.
- **Attention runs in bf16** on CPUs with bf16 units (:func:`prismatic.util.cpu.cpu_bf16_report`): in the
  towers, the ``qkv`` product hands bf16 to timm's unfused attention (``q @ k^T``, softmax, ``@ v``, on the bf16
  matrix units) instead of fp32 to the fused kernel; in the LLM, the attention function ``w8a8_bf16`` (registered with
  transformers' ``AttentionInterface``: its eager attention on bf16 inputs, the mask as the model built it) replaces
  ``sdpa`` / ``eager``. On the 2-core AMD EPYC of docs/benchmarks.md one DINOv2-L attention took 2.1 ms this way
  against 7.8 ms fused in fp32 (and 8.3 ms fused in bf16). ``attention="fp32"`` keeps the fused fp32 attention.
"""

from __future__ import annotations

import warnings
import weakref

import torch
import torch.nn as nn

from prismatic.util.cpu import cpu_bf16_report

#: Torch's quantized layers by key, for the custom op (which cannot take their TorchScript weights as an argument).
_LAYERS: "weakref.WeakValueDictionary[int, nn.Module]" = weakref.WeakValueDictionary()
ATTENTION = ("bf16", "fp32")


@torch.library.custom_op("prismatic::w8a8_linear", mutates_args=())
def w8a8_linear(x: torch.Tensor, key: int, out_features: int) -> torch.Tensor:
    """The int8 product of the registered layer ``key`` with fp32 ``x`` (fp32 out)."""
    return _LAYERS[key](x)


@w8a8_linear.register_fake
def _(x: torch.Tensor, key: int, out_features: int) -> torch.Tensor:
    return x.new_empty((*x.shape[:-1], out_features))


class W8A8Linear(nn.Module):
    """An int8 ``Linear``: takes any float input, returns ``out_dtype`` (fp32 unless set, e.g. bf16 for attention)."""

    def __init__(self, quantized: nn.Module, out_dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.quantized = quantized
        self.in_features, self.out_features = quantized.in_features, quantized.out_features
        self.out_dtype = out_dtype
        self._register()

    def _register(self) -> None:
        self.key = id(self.quantized)
        _LAYERS[self.key] = self.quantized

    def __setstate__(self, state: dict) -> None:  # a deep copy or an unpickled model registers its own weights
        super().__setstate__(state)
        self._register()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.float()
        if torch.compiler.is_compiling():
            y = torch.ops.prismatic.w8a8_linear(x, self.key, self.out_features)
        else:
            y = self.quantized(x)
        return y.to(self.out_dtype)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, out_dtype={self.out_dtype}"


def _bf16_attention(module: nn.Module) -> None:
    """Switch timm attention blocks whose products are int8 to unfused bf16 attention."""
    from timm.layers import Attention

    for attn in module.modules():
        plain = all(isinstance(getattr(attn, name, None), nn.Identity) for name in ("q_norm", "k_norm", "norm"))
        if (isinstance(attn, Attention) and isinstance(attn.qkv, W8A8Linear) and plain
                and getattr(attn, "gate", None) is None):
            attn.qkv.out_dtype = torch.bfloat16
            attn.fused_attn = False


BF16_ATTENTION = "w8a8_bf16"


def _bf16_attention_forward(module: nn.Module, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
                            attention_mask: torch.Tensor | None, scaling: float | None = None, dropout: float = 0.0,
                            **kwargs) -> tuple[torch.Tensor, None]:
    """transformers' eager attention on bf16 queries, keys and values; the output in the queries' dtype."""
    from transformers.models.llama.modeling_llama import eager_attention_forward

    if attention_mask is not None and attention_mask.is_floating_point():  # additive; fp32's minimum is -inf in
        bf16_min = torch.finfo(torch.bfloat16).min  # bf16, and a fully masked (padding) row would turn into NaN
        attention_mask = attention_mask.clamp(min=bf16_min).to(torch.bfloat16)
    out, _ = eager_attention_forward(module, query.bfloat16(), key.bfloat16(), value.bfloat16(), attention_mask,
                                     scaling=scaling if scaling is not None else query.shape[-1] ** -0.5,
                                     dropout=dropout, **kwargs)
    return out.to(query.dtype), None


def bf16_llm_attention(module: nn.Module) -> bool:
    """Switch a transformers model in sdpa / eager attention to :data:`BF16_ATTENTION`; returns whether it did."""
    config = getattr(module, "config", None)
    if getattr(config, "_attn_implementation", None) not in ("sdpa", "eager"):
        return False  # not a transformers model, or flash / flex attention: left as it is
    from transformers import AttentionInterface
    from transformers.masking_utils import AttentionMaskInterface, eager_mask

    AttentionInterface.register(BF16_ATTENTION, _bf16_attention_forward)
    AttentionMaskInterface.register(BF16_ATTENTION, eager_mask)
    module.set_attn_implementation(BF16_ATTENTION)
    return True


def _wrap(module: nn.Module, dynamic_linear: type) -> None:
    for name, child in module.named_children():
        if isinstance(child, dynamic_linear):
            setattr(module, name, W8A8Linear(child))
        else:
            _wrap(child, dynamic_linear)


def quantize_w8a8(module: nn.Module, attention: str | None = None) -> nn.Module:
    """Replace ``module``'s ``nn.Linear`` layers, in place, by :class:`W8A8Linear` (the rest becomes fp32).

    ``attention``: ``bf16`` or ``fp32`` for the attention of timm blocks and transformers models inside ``module``;
    by default bf16 where the CPU has bf16 units. CPU only (these layers have no CUDA kernels). The quantized engine is set to oneDNN where
    this torch has it (the fastest here, and the weights are packed for the engine in use).
    """
    from torch.ao.nn.quantized.dynamic import Linear as DynamicLinear
    from torch.ao.quantization import per_channel_dynamic_qconfig, quantize_dynamic

    if any(p.device.type != "cpu" for p in module.parameters()):
        raise ValueError("w8a8 runs on the CPU only (PyTorch's dynamically quantized Linear has no CUDA kernels); "
                         "use bf16 or bitsandbytes int8 / int4 on a GPU")
    if isinstance(module, nn.Linear):
        raise ValueError("quantize_w8a8 quantizes the linear layers inside a module, not a bare nn.Linear")
    if attention is not None and attention not in ATTENTION:
        raise ValueError(f"unknown w8a8 attention precision {attention!r}; use one of {list(ATTENTION)}")
    if "onednn" in torch.backends.quantized.supported_engines:
        torch.backends.quantized.engine = "onednn"
    module.float()
    with warnings.catch_warnings():  # torch.ao.quantization announces its move to torchao; the kernels stay in torch
        warnings.simplefilter("ignore")
        quantize_dynamic(module, {nn.Linear: per_channel_dynamic_qconfig}, dtype=torch.qint8, inplace=True)
    _wrap(module, DynamicLinear)
    if (attention or ("bf16" if cpu_bf16_report()[0] else "fp32")) == "bf16":
        _bf16_attention(module)
        bf16_llm_attention(module)
    return module


def is_w8a8(module: nn.Module) -> bool:
    """Whether ``module`` holds linear layers that :func:`quantize_w8a8` replaced."""
    return any(isinstance(m, W8A8Linear) for m in module.modules())
