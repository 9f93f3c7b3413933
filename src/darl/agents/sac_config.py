"""The configuration of a SAC learner (:mod:`darl.agents.sac`): :class:`SACConfig` (the
hyperparameters of docs/spec.md §7, validated on construction), :func:`updates_per_insert` (what
``training_intensity`` means) and the defaults of the divergent loss
(:func:`darl.agents.sac_losses.kl_schedule`).

Everything here is plain Python (no JAX arrays); :mod:`darl.agents.sac` re-exports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from darl.agents.networks import ACTIVATIONS, ACTOR_OUTPUTS, MATMUL_DTYPES

#: Defaults of the divergent loss (docs/spec.md §8): c_KL, alpha_KL and the linear decay window
#: [t_start, t_stop] in environment steps.
DEFAULT_KL_C = 1.0
DEFAULT_KL_ALPHA = 100.0
DEFAULT_KL_T_START = 0.0
DEFAULT_KL_T_STOP = 10e6


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_real(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (defaults follow docs/spec.md §7).

    Attributes:
        gamma: discount factor, in [0, 1).
        batch_size: transitions per gradient step (B), integer >= 1.
        actor_lr, critic_lr, alpha_lr: Adam learning rates (> 0).
        tau: Polyak coefficient of the target critic update, in (0, 1].
        init_temperature: initial alpha (> 0); ``log_alpha_0 = log(init_temperature)``.
        target_entropy: H_bar in nats of the squashed action distribution (finite; must be
            below the maximum entropy ``act_dim * log 2`` of a density on ``[-1, 1]^act_dim``,
            checked in :func:`darl.agents.sac.make_sac`). The paper uses 0.3, the reference
            code used 0.1.
        grad_clip: maximum global L2 norm of each gradient (critic, actor, temperature),
            applied by ``optax.clip_by_global_norm`` before Adam; > 0.
        hidden: hidden layer widths of both actor and critic, tuple of ints >= 1.
        output: actor output activation, ``"linear"`` or ``"sine"``
            (see :class:`darl.agents.networks.Actor`).
        warmup_steps: environment steps of random actions before learning starts (>= 0).
        training_intensity: RLlib meaning, transitions replayed / transitions inserted (> 0);
            see :func:`updates_per_insert`.
        buffer_capacity: replay capacity in transitions (>= 1).
        matmul_dtype: precision of the hidden layers' matrix products, ``"float32"`` (default)
            or ``"bfloat16"`` (mixed precision: bfloat16 kernels, inputs kept to ~16 bits,
            float32 accumulation, parameters and everything else float32; see
            :mod:`darl.agents.networks`). An addition to docs/spec.md §7 for bfloat16 matrix
            hardware; the presets keep float32.
        n_step: not in the paper (1 = the paper's one-step TD target). Steps of the
            multi-step return ``sum_{i<m} gamma^i r_{t+i} + gamma^m V(s_{t+m})``, ``m <=
            n_step`` cut at episode ends (:func:`darl.agents.replay.sample_many`); integer in
            [1, 64]. The intermediate steps are the stored (behaviour) actions, uncorrected.
        activation: hidden-layer activation of actor and critic, ``"relu"`` (default,
            docs/spec.md §7) or ``"tanh"`` (the reference's go-to-goal controller recipe,
            docs/spec.md §5).
        sine_layers: with ``output="sine"``, which hidden layers precede the sine output layer:
            ``"reference"`` (default: all but the last, as the reference's
            ``SirenOutFullyConnectedNetwork`` builds ``hiddens[:-1]`` then the sine layer, so
            512 x 512 becomes one hidden layer of 512) or ``"all"`` (darl's earlier reading:
            every hidden layer). See :attr:`actor_hidden`; the critic always has ``hidden``.
        critic_loss: ``"huber"`` (default: the reference's SAC, RLlib's Huber loss with
            delta 1 on each twin's TD errors) or ``"squared"`` (``0.5 x^2``, SAC eq. 5); see
            :func:`darl.agents.sac_losses.td_loss`.
        alpha_loss: the temperature loss's form, ``"alpha"`` (default: SAC eq. 18 as
            written, ``-alpha (log pi + H_bar)``) or ``"log_alpha"`` (the reference's, RLlib's
            SAC: ``-log_alpha (log pi + H_bar)``, a gradient without the factor alpha); see
            :func:`darl.agents.sac_losses.alpha_loss`. The ``paper`` preset uses the
            reference's (docs/spec.md §12.4).
    """

    gamma: float = 0.99
    batch_size: int = 256
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    tau: float = 0.005
    init_temperature: float = 1.0
    target_entropy: float = 0.3
    grad_clip: float = 10.0
    hidden: tuple[int, ...] = (512, 512)
    output: str = "linear"
    warmup_steps: int = 1500
    training_intensity: float = 3.0
    buffer_capacity: int = 1_000_000
    matmul_dtype: str = "float32"
    activation: str = "relu"
    n_step: int = 1
    critic_loss: str = "huber"
    sine_layers: str = "reference"
    alpha_loss: str = "alpha"

    def __post_init__(self) -> None:
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field and its allowed range."""

        def real(name: str) -> float:
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v):
                raise ValueError(f"sac.{name} must be a finite real number, got {v!r}")
            return float(v)

        def integer(name: str, low: int) -> None:
            v = getattr(self, name)
            if not _is_int(v) or v < low:
                raise ValueError(f"sac.{name} must be an integer >= {low}, got {v!r}")

        if not 0.0 <= real("gamma") < 1.0:
            raise ValueError(f"sac.gamma must be in [0, 1), got {self.gamma!r}")
        integer("batch_size", 1)
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature", "grad_clip"):
            if not real(name) > 0.0:
                raise ValueError(f"sac.{name} must be in (0, inf), got {getattr(self, name)!r}")
        if not 0.0 < real("tau") <= 1.0:
            raise ValueError(f"sac.tau must be in (0, 1], got {self.tau!r}")
        real("target_entropy")
        if not real("training_intensity") > 0.0:
            raise ValueError(
                f"sac.training_intensity must be in (0, inf), got {self.training_intensity!r}"
            )
        if (
            not isinstance(self.hidden, tuple)
            or len(self.hidden) == 0
            or not all(_is_int(h) and h >= 1 for h in self.hidden)
        ):
            raise ValueError(
                f"sac.hidden must be a non-empty tuple of integers >= 1, got {self.hidden!r}"
            )
        if self.output not in ACTOR_OUTPUTS:
            raise ValueError(f"sac.output must be one of {ACTOR_OUTPUTS}, got {self.output!r}")
        integer("warmup_steps", 0)
        integer("buffer_capacity", 1)
        if self.matmul_dtype not in MATMUL_DTYPES:
            raise ValueError(
                f"sac.matmul_dtype must be one of {MATMUL_DTYPES}, got {self.matmul_dtype!r}"
            )
        if not _is_int(self.n_step) or not 1 <= self.n_step <= 64:
            raise ValueError(f"sac.n_step must be an integer in [1, 64], got {self.n_step!r}")
        if self.critic_loss not in ("squared", "huber"):
            raise ValueError(
                f"sac.critic_loss must be one of ('squared', 'huber'), got {self.critic_loss!r}"
            )
        if self.sine_layers not in ("reference", "all"):
            raise ValueError(
                f"sac.sine_layers must be one of ('reference', 'all'), got {self.sine_layers!r}"
            )
        if self.alpha_loss not in ("alpha", "log_alpha"):
            raise ValueError(
                f"sac.alpha_loss must be one of ('alpha', 'log_alpha'), got {self.alpha_loss!r}"
            )
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"sac.activation must be one of {tuple(ACTIVATIONS)}, got {self.activation!r}"
            )


def actor_hidden(config: SACConfig) -> tuple[int, ...]:
    """The actor's hidden widths: ``hidden``, or ``hidden[:-1]`` for a sine output with
    ``sine_layers="reference"`` (possibly empty: the sine layer then reads the observation)."""
    if config.output == "sine" and config.sine_layers == "reference":
        return tuple(config.hidden[:-1])
    return tuple(config.hidden)


def updates_per_insert(config: SACConfig) -> float:
    """Gradient updates per inserted transition: ``training_intensity / batch_size``.

    RLlib meaning of training intensity: ``intensity = replayed / inserted`` transitions.
    One update replays ``B = batch_size`` transitions, so one update is done per
    ``B / intensity`` inserted transitions. Defaults: ``3 / 256 ~ 0.0117`` updates per
    transition, i.e. one update every ~85.3 environment transitions.
    """
    return config.training_intensity / config.batch_size
