"""``darl export``: a trained policy as an ONNX model (needs the ``[export]`` extra).

Usage::

    darl export runs/s2_darl --out darl_evader.onnx               # the final evader
    darl export runs/s2_darl --policy 1 --out darl_adversary1.onnx  # learned adversary policy 1
    darl evaluate --evader darl_evader.onnx --preset quick         # play it (onnxruntime, mean)

The model maps float32 observations (batch, D) to ``action`` (the mean action ``tanh(mu)``,
normalised thrust in [-1, 1]^3, times 0.15 N in the env), ``log_std`` and ``mean``
(pre-squash); its metadata states the observation layout (:mod:`darl.export.metadata`).
Prints a JSON summary (file, observation size and layout, config sha256, the check's largest
|ONNX - JAX|). Errors are one line (``darl: error: ...``, exit 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``darl export`` to the top-level sub-parsers."""
    from darl.cli.args import command

    e = command(
        subparsers,
        "export",
        help="a trained evader or learned adversary policy as an ONNX model",
        description="Write the policy of a finished run as an ONNX model, for use outside "
        "darl (needs the export extra: pip install 'darl[export]'). The model maps float32 "
        "observations (batch, D) to the mean action (normalised thrust in [-1, 1]^3), its "
        "log_std and pre-squash mean; its metadata states the observation layout. Prints a "
        "JSON summary, including the largest difference between ONNX and JAX outputs on a "
        "check batch.",
        examples="  darl export runs/darl --out darl_evader.onnx\n"
        "  darl export runs/darl --policy 1 --out darl_adversary1.onnx\n"
        "  darl evaluate --evader darl_evader.onnx --preset quick     # play the model",
    )
    e.add_argument(
        "run_dir",
        type=Path,
        metavar="RUN_DIR",
        help="a finished Stage I or Stage II run directory",
    )
    e.add_argument(
        "--policy",
        default="evader",
        metavar="evader|K",
        help="evader (default: the run's final evader) or K (learned adversary policy K of a "
        "Stage II run, from 0)",
    )
    e.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="FILE.onnx",
        help="the model file to write",
    )
    e.set_defaults(func=run)
    return e


def run(args) -> int:
    from darl.export.policy import export_policy

    summary = export_policy(args.run_dir, args.out, args.policy)
    summary.pop("metadata")
    print(json.dumps(summary, indent=2))
    return 0
