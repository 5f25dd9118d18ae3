"""Backbones: a causal transformer over ``[text | map | image | det | mapq]`` prefix tokens,
then one rollout step of agent tokens at a time against the cached prefix.

Interface (both implementations):

- ``encode_prefix(x (B, L, D), mask (B, L)) -> (h (B, L, D), cache)``: causal attention over
  the context prefix; ``cache`` holds every layer's keys and values (the KV cache).
- ``step(x (B, A, D), mask (B, A), cache) -> h (B, A, D)``: the agent tokens of one rollout
  step attend to the cached prefix and to each other; the cache is left as it was, so a
  rollout step costs the agent tokens only and every step sees the same context (the
  transition ``z_{t+1} = f(z_t, context)`` of the paper).
- ``repeat_cache(cache, n)``: the cache repeated ``n`` times per sample along the batch axis
  (GRPO groups share their scene's prefix, encoded once).
- ``begin_steps(cache, mask) -> cache``: the cache prepared for a rollout's steps with agent
  mask ``mask`` (B, A): what does not change between steps (the attention mask; without
  gradients, key / value buffers with room for the agents) is built once; ``step`` accepts the
  plain or the prepared cache.

Compact: agent tokens of a step attend to each other bidirectionally. Qwen2: Hugging Face's
causal mask applies inside the step too (slot order ego, reactive, background), which is the
one difference between the two.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from maple.errors import MapleInputError
from maple.model.config import ModelConfig


@dataclass
class PrefixCache:
    """Compact backbone cache: per layer keys/values ``(B, heads, L, d_head)`` and the prefix
    key mask ``(B, L)``."""

    keys: list[Tensor]
    values: list[Tensor]
    mask: Tensor

    @property
    def length(self) -> int:
        return int(self.mask.shape[1])


@dataclass
class StepCache:
    """A compact-backbone prefix cache prepared for the steps of one rollout
    (:meth:`CompactBackbone.begin_steps`): ``agent_mask`` (B, A) of the step tokens,
    ``allowed`` (B, 1, 1, L + A) the attention mask (the same for every query),
    ``buffers`` per layer (keys, values) (B, heads, L + A, d_head) with the prefix in front
    (None when gradients are on)."""

    prefix: PrefixCache
    agent_mask: Tensor
    allowed: Tensor
    buffers: list[tuple[Tensor, Tensor]] | None

    @property
    def length(self) -> int:
        return self.prefix.length


def full_sequence_mask(pmask: Tensor, amask: Tensor) -> Tensor:
    """The attention mask (B, 1, L + A, L + A) of ``[prefix | agents]`` in one pass, the
    reference of a cached step: the prefix causal, the agents attending to the prefix and to
    each other; padded keys (``pmask`` (B, L), ``amask`` (B, A) False) are never attended."""
    L, A = pmask.shape[1], amask.shape[1]
    allowed = torch.ones(L + A, L + A, dtype=torch.bool, device=pmask.device).tril()
    allowed[L:, L:] = True
    keymask = torch.cat([pmask, amask], 1)
    return (allowed[None] & keymask[:, None, :])[:, None]


class Block(nn.Module):
    """Pre-norm transformer block with multi-head self-attention (optionally against a cached
    prefix) and a GELU MLP."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        D, self.h = cfg.d_model, cfg.n_heads
        self.norm1 = nn.LayerNorm(D)
        self.qkv = nn.Linear(D, 3 * D)
        self.proj = nn.Linear(D, D)
        self.norm2 = nn.LayerNorm(D)
        self.ff = nn.Sequential(nn.Linear(D, cfg.mlp_ratio * D), nn.GELU(),
                                nn.Linear(cfg.mlp_ratio * D, D))
        # no dropout op at all when it is off (one dispatch less per use)
        self.drop = nn.Dropout(cfg.dropout) if cfg.dropout > 0 else nn.Identity()
        self.p_drop = cfg.dropout

    def _qkv(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Queries, keys and values (B, h, N, dh) of ``x`` (B, N, D)."""
        B, N, D = x.shape
        qkv = self.qkv(self.norm1(x)).view(B, N, 3, self.h, D // self.h).permute(2, 0, 3, 1, 4)
        return qkv.unbind(0)

    def _finish(self, x: Tensor, a: Tensor) -> Tensor:
        B, _, N, _ = a.shape
        x = x + self.drop(self.proj(a.transpose(1, 2).reshape(B, N, -1)))
        return x + self.drop(self.ff(self.norm2(x)))

    def forward(self, x: Tensor, allowed: Tensor, past: tuple[Tensor, Tensor] | None = None
                ) -> tuple[Tensor, Tensor, Tensor]:
        """``x`` (B, N, D); ``allowed`` (B, 1, N, N_past + N) bool (True: may attend).
        Returns the output and this block's keys and values for ``x``."""
        q, k, v = self._qkv(x)
        kk, vv = (k, v) if past is None else (torch.cat([past[0], k], 2),
                                              torch.cat([past[1], v], 2))
        a = F.scaled_dot_product_attention(q, kk, vv, attn_mask=allowed,
                                           dropout_p=self.p_drop if self.training else 0.0)
        return self._finish(x, a), k, v

    def step_into(self, x: Tensor, allowed: Tensor, kbuf: Tensor, vbuf: Tensor) -> Tensor:
        """``forward`` against a cached prefix held in preallocated ``kbuf`` / ``vbuf`` (B, h,
        L + N, dh) whose last N rows receive this step's keys and values (no gradients: the
        buffers are written in place)."""
        q, k, v = self._qkv(x)
        n = x.shape[1]
        kbuf[:, :, -n:] = k
        vbuf[:, :, -n:] = v
        a = F.scaled_dot_product_attention(q, kbuf, vbuf, attn_mask=allowed,
                                           dropout_p=self.p_drop if self.training else 0.0)
        return self._finish(x, a)


class CompactBackbone(nn.Module):
    """The built-in causal transformer (default; fast on a CPU)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.blocks = nn.ModuleList([Block(cfg) for _ in range(cfg.n_layers)])
        self.norm = nn.LayerNorm(cfg.d_model)

    def encode_prefix(self, x: Tensor, mask: Tensor) -> tuple[Tensor, PrefixCache]:
        L = x.shape[1]
        causal = torch.ones(L, L, dtype=torch.bool, device=x.device).tril()
        allowed = (causal[None] & mask[:, None, :])[:, None]  # (B, 1, L, L)
        keys, values = [], []
        for blk in self.blocks:
            x, k, v = blk(x, allowed)
            keys.append(k)
            values.append(v)
        return self.norm(x), PrefixCache(keys, values, mask)

    def begin_steps(self, cache: PrefixCache, mask: Tensor) -> StepCache:
        """The cache of a rollout whose steps all feed agents with validity ``mask`` (B, A):
        the attention mask built once, and (without gradients) key / value buffers that hold
        the prefix followed by room for the step's agents."""
        A = mask.shape[1]
        keymask = torch.cat([cache.mask, mask], dim=1)  # (B, L + A)
        allowed = keymask[:, None, None, :]  # broadcast over the A queries (no copy)
        bufs = None
        if not torch.is_grad_enabled():
            bufs = []
            for k, v in zip(cache.keys, cache.values, strict=True):
                kb = k.new_empty(*k.shape[:2], k.shape[2] + A, k.shape[3])
                vb = v.new_empty(kb.shape)
                kb[:, :, :-A] = k
                vb[:, :, :-A] = v
                bufs.append((kb, vb))
        return StepCache(cache, mask, allowed, bufs)

    def step(self, x: Tensor, mask: Tensor, cache: PrefixCache | StepCache) -> Tensor:
        if not isinstance(cache, StepCache) or cache.agent_mask is not mask:
            cache = self.begin_steps(cache.prefix if isinstance(cache, StepCache) else cache,
                                     mask)
        if cache.buffers is not None and not torch.is_grad_enabled():
            for blk, (kb, vb) in zip(self.blocks, cache.buffers, strict=True):
                x = blk.step_into(x, cache.allowed, kb, vb)
        else:
            pc = cache.prefix
            for blk, k, v in zip(self.blocks, pc.keys, pc.values, strict=True):
                x, _, _ = blk(x, cache.allowed, past=(k, v))
        return self.norm(x)

    def full(self, prefix: Tensor, pmask: Tensor, agents: Tensor, amask: Tensor) -> Tensor:
        """Reference without a cache: the whole sequence ``[prefix | agents]`` re-encoded
        (prefix causal, agents attending to the prefix and to each other); returns the agent
        outputs. Equals ``step(agents, amask, encode_prefix(prefix, pmask)[1])``."""
        L = prefix.shape[1]
        allowed = full_sequence_mask(pmask, amask)
        x = torch.cat([prefix, agents], 1)
        for blk in self.blocks:
            x, _, _ = blk(x, allowed)
        return self.norm(x)[:, L:]

    @staticmethod
    def repeat_cache(cache: PrefixCache, n: int) -> PrefixCache:
        if n == 1:
            return cache
        rep = lambda t: t.repeat_interleave(n, dim=0)  # noqa: E731
        return PrefixCache([rep(k) for k in cache.keys], [rep(v) for v in cache.values],
                           rep(cache.mask))


# Qwen2 presets: the architecture fields of the released Qwen2.5 configs (config.json of
# Qwen/Qwen2.5-0.5B and Qwen/Qwen2.5-1.5B on the Hugging Face hub); "tiny" is for tests.
QWEN2_PRESETS: dict[str, dict] = {
    "tiny": dict(hidden_size=64, intermediate_size=128, num_hidden_layers=2,
                 num_attention_heads=4, num_key_value_heads=2, rope_theta=10000.0),
    "qwen2.5-0.5b": dict(hidden_size=896, intermediate_size=4864, num_hidden_layers=24,
                         num_attention_heads=14, num_key_value_heads=2, rope_theta=1e6),
    "qwen2.5-1.5b": dict(hidden_size=1536, intermediate_size=8960, num_hidden_layers=28,
                         num_attention_heads=12, num_key_value_heads=2, rope_theta=1e6),
}


@dataclass
class QwenCache:
    """Qwen2 backbone cache: Hugging Face's ``DynamicCache`` of the prefix and its mask."""

    cache: object
    mask: Tensor

    @property
    def length(self) -> int:
        return int(self.mask.shape[1])


class Qwen2Backbone(nn.Module):
    """Adapter around ``transformers.Qwen2Model`` driven through ``inputs_embeds``.

    Tokens are projected from ``d_model`` to the LLM's hidden size and back. Built from a
    preset with random weights, or from ``qwen_path`` (a local Hugging Face folder; nothing is
    downloaded: ``local_files_only``)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        try:
            from transformers import Qwen2Config, Qwen2Model
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise MapleInputError("the qwen2 backbone needs the 'transformers' package "
                                  "(pip install transformers)", field="model.backbone") from e
        if cfg.qwen_path:
            path = Path(cfg.qwen_path)
            if not (path / "config.json").is_file():
                raise MapleInputError("no Hugging Face config.json in this folder",
                                      source=path, field="model.qwen_path")
            self.llm = Qwen2Model.from_pretrained(str(path), local_files_only=True)
        else:
            qc = Qwen2Config(vocab_size=16, max_position_embeddings=4096, rms_norm_eps=1e-6,
                             **QWEN2_PRESETS[cfg.qwen_preset])
            qc._attn_implementation = "sdpa"
            self.llm = Qwen2Model(qc)
        self.llm.embed_tokens = None  # inputs_embeds only: the word embeddings are unused
        hidden = self.llm.config.hidden_size
        self.inp = nn.Linear(cfg.d_model, hidden)
        self.out = nn.Linear(hidden, cfg.d_model)

    def encode_prefix(self, x: Tensor, mask: Tensor) -> tuple[Tensor, QwenCache]:
        o = self.llm(inputs_embeds=self.inp(x), attention_mask=mask.long(), use_cache=True)
        return self.out(o.last_hidden_state), QwenCache(o.cache, mask)

    def begin_steps(self, cache: QwenCache, mask: Tensor) -> QwenCache:
        """Nothing to prepare: Hugging Face's cache grows by a step and is cropped back."""
        return cache

    def _additive(self, allowed: Tensor) -> Tensor:
        """A prepared 4D mask (B, 1, q, kv) for Hugging Face (used as given): 0 where a query
        may attend, the dtype's lowest value elsewhere (a row with no allowed key stays finite)."""
        dt = self.inp.weight.dtype
        return torch.zeros(allowed.shape, dtype=dt, device=allowed.device).masked_fill(
            ~allowed, torch.finfo(dt).min)

    def step(self, x: Tensor, mask: Tensor, cache: QwenCache) -> Tensor:
        """One rollout step: the step's agent tokens see the cached prefix and each other (the
        compact backbone's step mask, not the LLM's causal one: the ego in slot 0 sees the
        agents of its own step), and nothing of earlier steps."""
        B, A = x.shape[:2]
        L = cache.length
        pos = torch.arange(L, L + A, device=x.device).expand(B, -1)
        keymask = torch.cat([cache.mask, mask], dim=1)  # (B, L + A)
        am = self._additive(keymask[:, None, None, :].expand(B, 1, A, L + A))
        o = self.llm(inputs_embeds=self.inp(x), attention_mask=am, cache=cache.cache,
                     use_cache=True, position_ids=pos)
        cache.cache.crop(-A)  # drop this step's keys: the cache holds the prefix only
        return self.out(o.last_hidden_state)

    def full(self, prefix: Tensor, pmask: Tensor, agents: Tensor, amask: Tensor) -> Tensor:
        """Reference without a cache: ``[prefix | agents]`` through the LLM in one call (prefix
        causal, agents attending to the prefix and to each other, as in :meth:`step`)."""
        L = prefix.shape[1]
        allowed = full_sequence_mask(pmask, amask)
        o = self.llm(inputs_embeds=self.inp(torch.cat([prefix, agents], 1)),
                     attention_mask=self._additive(allowed))
        return self.out(o.last_hidden_state[:, L:])

    @staticmethod
    def repeat_cache(cache: QwenCache, n: int) -> QwenCache:
        if n == 1:
            return cache
        import copy

        c = copy.copy(cache.cache)
        c.layers = [copy.copy(layer) for layer in cache.cache.layers]
        for layer in c.layers:
            layer.keys = layer.keys.repeat_interleave(n, dim=0)
            layer.values = layer.values.repeat_interleave(n, dim=0)
        return QwenCache(c, cache.mask.repeat_interleave(n, dim=0))


def build_backbone(cfg: ModelConfig) -> nn.Module:
    if cfg.backbone == "compact":
        return CompactBackbone(cfg)
    if cfg.backbone == "qwen2":
        return Qwen2Backbone(cfg)
    raise MapleInputError(f"unknown backbone {cfg.backbone!r} (expected compact or qwen2)",
                          field="model.backbone")
