"""The Stage II section of a run config: the methods (docs/spec.md §9) and :class:`Stage2Config`
(timeline, divergent loss and the evader options beyond the paper, §8 and §11.3).

Re-exported by :mod:`darl.runfmt.config`, where the whole :class:`~darl.runfmt.config.TrainConfig`
is assembled; nothing here imports JAX.
"""

from __future__ import annotations

from dataclasses import dataclass

from darl.config import check_float, check_int

# --------------------------------------------------------------------------------------
# Methods (docs/spec.md §9)
# --------------------------------------------------------------------------------------


UPDATE_COUNTING = ("steps", "inserts")
"""What the adversary policies' update credit counts (:attr:`Stage2Config.update_counting`)."""


@dataclass(frozen=True)
class MethodSpec:
    """A Stage II method: number of adversary policies, divergent loss on/off, actor output."""

    name: str
    n_policies: int
    divergent: bool
    output: str
    description: str


METHODS: dict[str, MethodSpec] = {
    "sa": MethodSpec("sa", 1, False, "linear", "single adversary policy, no divergent loss"),
    "ma": MethodSpec("ma", 2, False, "linear", "two adversary policies, no divergent loss"),
    "darl": MethodSpec("darl", 2, True, "sine", "two policies, divergent loss, sine output"),
    "nsa": MethodSpec("nsa", 2, True, "linear", "two policies, divergent loss, linear output"),
}


def method_spec(name: str) -> MethodSpec:
    """The :class:`MethodSpec` of a method id (case-insensitive: SA, MA, DARL, NSA).

    Raises ``ValueError`` listing the allowed ids for an unknown name.
    """
    key = str(name).lower()
    if key not in METHODS:
        raise ValueError(
            f"stage2.method must be one of {sorted(m.upper() for m in METHODS)} "
            f"(case-insensitive), got {name!r}"
        )
    return METHODS[key]


@dataclass(frozen=True)
class Stage2Config:
    """Stage II (docs/spec.md §8, §9).

    Attributes:
        method: ``SA``, ``MA``, ``DARL`` or ``NSA`` (case-insensitive, stored lower case).
        n_policies: adversary policies; 0 = the method's (SA 1, others 2).
        total_steps: t_train, env steps of Stage II (paper 30M).
        t_update: env step at which the adversaries freeze and the evader starts learning
            (paper 12M); must be <= total_steps.
        kl_alpha: alpha of the divergent-loss weight w(t) = alpha * schedule(t) (paper 100).
        kl_c: c_KL, target KL in nats per action dimension (1.0).
        kl_t_start, kl_t_stop: linear decay window of schedule(t), env steps (0, 10M).
        unopposed_fraction: not in the paper (0 = off). In the evader phase each training
            episode is, with this probability, played against adversaries that do not thrust
            (as the ``zero`` adversaries of the test), so that the evader keeps flying to its
            goal around bodies that stand still.
        evader_n_step: not in the paper (0 = ``sac.n_step``, which also sets Stage I). Steps
            of the evader's multi-step TD target in Stage II alone, integer in [0, 64]
            (``sac.n_step``'s meaning); the ``quick`` preset's 10 was measured on a Stage I
            trained with one-step targets (docs/results.md, "Settings beyond the paper").
        update_counting: what an adversary policy's update credit counts. ``"steps"``
            (default, the reference): environment steps, as the evader's, so that every
            trained policy makes the same number of updates whatever its share of the data
            (RLlib trains each policy once per sampling round on an equal share of the
            batch, docs/spec.md §7); ``"inserts"`` (darl's earlier reading): transitions
            inserted into the policy's own buffer, so that SA's one policy, fed by both
            adversaries every episode, makes twice the updates of an MA or DARL policy.
    """

    method: str = "darl"
    n_policies: int = 0
    total_steps: int = 30_000_000
    t_update: int = 12_000_000
    kl_alpha: float = 100.0
    kl_c: float = 1.0
    kl_t_start: float = 0.0
    kl_t_stop: float = 10_000_000.0
    unopposed_fraction: float = 0.0
    evader_n_step: int = 0
    update_counting: str = "steps"

    def __post_init__(self) -> None:
        if not isinstance(self.method, str):
            raise ValueError(f"stage2.method must be a string, got {self.method!r}")
        object.__setattr__(self, "method", method_spec(self.method).name)
        check_int("stage2.n_policies", self.n_policies, low=0, high=64)
        check_int("stage2.total_steps", self.total_steps, low=1)
        check_int("stage2.t_update", self.t_update, low=0, high=self.total_steps)
        check_float("stage2.kl_alpha", self.kl_alpha, low=0.0)
        check_float("stage2.kl_c", self.kl_c)
        check_float("stage2.kl_t_start", self.kl_t_start, low=0.0)
        check_float("stage2.kl_t_stop", self.kl_t_stop, low=self.kl_t_start)
        check_float(
            "stage2.unopposed_fraction", self.unopposed_fraction, low=0.0, high=1.0, high_open=True
        )
        check_int("stage2.evader_n_step", self.evader_n_step, low=0, high=64)
        if self.update_counting not in UPDATE_COUNTING:
            raise ValueError(
                f"stage2.update_counting must be one of {UPDATE_COUNTING}, "
                f"got {self.update_counting!r}"
            )
        spec = method_spec(self.method)
        if self.n_policies and spec.divergent and self.n_policies < 2:
            raise ValueError(
                f"stage2.n_policies must be >= 2 for method {spec.name.upper()} (divergent "
                f"loss), got {self.n_policies}"
            )

    @property
    def spec(self) -> MethodSpec:
        return method_spec(self.method)

    @property
    def num_policies(self) -> int:
        """Resolved number of adversary policies."""
        return self.n_policies or self.spec.n_policies
