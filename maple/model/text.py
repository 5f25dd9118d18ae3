"""A small built-in word vocabulary for scenario descriptions (no tokenizer download).

Words are lower-cased runs of letters and digits. The vocabulary holds the words of the
generator's scenario names and description templates plus common driving words; any other word
maps to one of ``hash_buckets`` extra rows by a stable CRC32 hash, so real-data descriptions
still get distinct ids.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Sequence

import torch

PAD, UNK = 0, 1
_WORDS = """
a an the of in on at to from for with and or by behind ahead front side left right straight
lane lanes road highway ramp exit entry merge merging junction intersection t 4 way
signalized non unsignalized turn turning cross crossing crosses pedestrian pedestrians walker
cyclist bicycle bike vehicle vehicles car cars truck trucks emergency ambulance police fire
parked parking obstacle obstacles accident construction cone cones barrier debris hazard
overtake overtaking pass passing opposite oncoming traffic flow actor actors slow fast
cut cutin in invading yield yielding give priority stop sign signs light lights red yellow
green brake braking hard sudden runs running run dynamic object static sequential change
changes changing two ways lead leading follow following ego route must should while waits
wait approaching approach enters entering leaves leaving into out onto across near far
metres meters m s seconds km h speed speeds limit queue queued dense light medium sparse
""".split()
VOCAB = {w: i + 2 for i, w in enumerate(dict.fromkeys(_WORDS))}
_TOKEN = re.compile(r"[a-z0-9]+")


def split_words(text: str) -> list[str]:
    """CamelCase and snake_case are split too: 'HighwayCutIn' -> ['highway', 'cut', 'in']."""
    text = re.sub(r"(?<=[a-z])(?=[A-Z])", " ", text).replace("_", " ")
    return _TOKEN.findall(text.lower())


def vocab_size(hash_buckets: int) -> int:
    return 2 + len(VOCAB) + hash_buckets


def word_id(word: str, hash_buckets: int) -> int:
    if word in VOCAB:
        return VOCAB[word]
    if hash_buckets <= 0:
        return UNK
    return 2 + len(VOCAB) + zlib.crc32(word.encode()) % hash_buckets


def tokenize(texts: Sequence[str], max_len: int, hash_buckets: int
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """Token ids ``(B, max_len)`` int64 (PAD-padded) and mask ``(B, max_len)`` bool.

    An empty text gets a single UNK token so that every sample has one valid text token."""
    ids = torch.full((len(texts), max_len), PAD, dtype=torch.int64)
    for b, text in enumerate(texts):
        words = split_words(text)[:max_len] or ["\0"]
        ids[b, : len(words)] = torch.tensor([word_id(w, hash_buckets) if w != "\0" else UNK
                                             for w in words])
    return ids, ids != PAD
