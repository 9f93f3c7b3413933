"""The on-disk run format: what every layer reads and no layer above writes differently.

A run directory holds a typed configuration (:mod:`darl.runfmt.config`, its Stage II section
and methods in :mod:`darl.runfmt.stage2_config`, the preset files, typed-value checks, retired
options and ``[eval]`` in :mod:`darl.runfmt.sections`; the packaged presets are the TOML files
in ``darl/runfmt/presets``) and checkpoints (:mod:`darl.runfmt.checkpoint`, their array files
in :mod:`darl.runfmt.arrayfile`, written through :mod:`darl.runfmt.durable`).

Training (:mod:`darl.train`) writes this format; evaluation, export and reproduction read it
from here without importing the trainers. The package imports only from ``darl.config``,
``darl.world`` and ``darl.agents``.
"""
