"""Training infrastructure shared by the stages (pretrain -> sft -> rl).

- :mod:`maple.train.loop`: ``run_loop``, the generic loop (``LoopConfig``, ``StepOutput``).
- :mod:`maple.train.checkpoint`: safetensors + JSON checkpoints, written atomically.
- :mod:`maple.train.optim`: AdamW groups, warm-up + cosine schedule, gradient clipping.
- :mod:`maple.train.metrics`: JSON-lines metrics and running means.
- :mod:`maple.train.hooks`: the observer interface (Rerun logger and others).
- :mod:`maple.train.distributed`: torchrun / DDP helpers.

Configuration files are read by :mod:`maple.configio`.
"""
