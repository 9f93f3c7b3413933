"""The PyTorch reference SAC that ``darl bench learner`` times against :mod:`darl.agents.sac`.

torch is imported lazily (optional ``[bench]`` extra); see :class:`TorchSAC`.
"""

from __future__ import annotations

import math
import time

import numpy as np


class TorchSAC:
    """The SAC update of :mod:`darl.agents.sac` written in PyTorch (float32, eager; with
    ``cfg.matmul_dtype="bfloat16"`` the losses run under ``torch.autocast`` with bfloat16,
    network outputs cast back to float32).

    Same networks (ReLU MLPs; actor ``obs -> hidden -> [mean, log_std]`` with the config's
    output head; twin critic on ``concat(obs, action)``), same losses (twin-Q critic loss with
    the soft TD target of the target critic, reparameterised tanh-Gaussian actor loss with the
    stable ``log(1 - tanh^2)``, temperature loss on ``log_alpha``), each gradient computed from
    the same parameter snapshot, clipped by global norm (``torch.nn.utils.clip_grad_norm_``)
    and applied with Adam, then Polyak averaging of the target critic.

    Raises ``ImportError`` when torch is not installed.
    """

    def __init__(
        self, cfg, obs_dim: int, act_dim: int, threads: int, seed: int = 0, device: str = "cpu"
    ):
        import torch
        from torch import nn

        if device not in ("cpu", "cuda"):
            raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
        if device == "cuda" and not torch.cuda.is_available():
            raise ValueError("torch_device='cuda' but torch sees no CUDA device")
        self.device = device

        from darl.agents.networks import LOG_STD_MAX, LOG_STD_MIN

        self.torch = torch
        self.version = torch.__version__
        self.set_threads(threads)
        torch.manual_seed(seed)
        self.cfg = cfg
        self.act_dim = act_dim
        self.log_std_bounds = (LOG_STD_MIN, LOG_STD_MAX)

        def mlp(d_in: int, d_out: int) -> nn.Sequential:
            layers: list[nn.Module] = []
            for h in cfg.hidden:
                layers += [nn.Linear(d_in, h), nn.ReLU()]
                d_in = h
            layers.append(nn.Linear(d_in, d_out))
            return nn.Sequential(*layers).to(device)

        self.actor = mlp(obs_dim, 2 * act_dim)
        self.q1 = mlp(obs_dim + act_dim, 1)
        self.q2 = mlp(obs_dim + act_dim, 1)
        self.t1 = mlp(obs_dim + act_dim, 1)
        self.t2 = mlp(obs_dim + act_dim, 1)
        self.t1.load_state_dict(self.q1.state_dict())
        self.t2.load_state_dict(self.q2.state_dict())
        for p in [*self.t1.parameters(), *self.t2.parameters()]:
            p.requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_temperature), requires_grad=True, device=device
        )
        self.actor_params = list(self.actor.parameters())
        self.critic_params = [*self.q1.parameters(), *self.q2.parameters()]
        self.target_params = [*self.t1.parameters(), *self.t2.parameters()]
        self.actor_opt = torch.optim.Adam(self.actor_params, lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic_params, lr=cfg.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
        self.last_critic_loss = float("nan")

    def set_threads(self, threads: int) -> None:
        self.torch.set_num_threads(threads)
        self.threads = self.torch.get_num_threads()

    # ---- weights from the JAX learner (for equivalence checks)
    def load_jax_state(self, state) -> None:
        """Copy actor, critic and target-critic weights and ``log_alpha`` from a ``SACState``
        (flax ``Dense`` kernel ``[in, out]`` -> ``nn.Linear`` weight ``[out, in]``)."""
        torch = self.torch

        def load(seq, tree) -> None:
            linears = [m for m in seq if isinstance(m, torch.nn.Linear)]
            with torch.no_grad():
                for i, lin in enumerate(linears):
                    d = tree[f"Dense_{i}"]
                    lin.weight.copy_(torch.from_numpy(np.array(d["kernel"]).T.copy()))
                    lin.bias.copy_(torch.from_numpy(np.array(d["bias"])))  # copy_ moves devices

        load(self.actor, state.actor_params["params"]["MLP_0"])
        for seq, name in ((self.q1, "q1"), (self.q2, "q2")):
            load(seq, state.critic_params["params"][name])
        for seq, name in ((self.t1, "q1"), (self.t2, "q2")):
            load(seq, state.target_critic_params["params"][name])
        with torch.no_grad():
            self.log_alpha.copy_(torch.tensor(float(state.log_alpha)))

    # ---- pieces
    def _policy(self, obs):
        z = self.actor(obs).float()  # float32 after a bfloat16 autocast layer
        if self.cfg.output == "sine":
            mean, log_std = self.torch.sin(z).chunk(2, dim=-1)
        else:
            mean, log_std = z.chunk(2, dim=-1)
            log_std = log_std.clamp(*self.log_std_bounds)
        return mean, log_std

    def _sample(self, obs, eps):
        """``a = tanh(mean + std eps)`` and ``log pi(a|s)`` (SAC eq. 26, stable tanh term)."""
        F = self.torch.nn.functional
        mean, log_std = self._policy(obs)
        u = mean + log_std.exp() * eps
        gauss = -0.5 * eps.square() - log_std - 0.5 * math.log(2.0 * math.pi)
        log1m_tanh_sq = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        return self.torch.tanh(u), (gauss - log1m_tanh_sq).sum(-1)

    def _twin(self, n1, n2, obs, action):
        x = self.torch.cat([obs, action], dim=-1)
        return self.torch.cat([n1(x), n2(x)], dim=-1).float()

    def losses(self, batch: dict, eps_next, eps):
        """``(critic_loss, actor_loss, alpha_loss, log_prob)`` from the current parameters.

        ``eps_next`` / ``eps``: standard-normal noise ``[B, act_dim]`` of the next-action and
        the policy samples (``batch`` values: torch tensors).
        """
        torch = self.torch
        cfg = self.cfg
        alpha = self.log_alpha.exp()
        with torch.no_grad():
            next_action, next_log_prob = self._sample(batch["next_obs"], eps_next)
            next_q = self._twin(self.t1, self.t2, batch["next_obs"], next_action)
            soft_v = next_q.min(dim=-1).values - alpha * next_log_prob
            y = batch["reward"] + cfg.gamma * (1.0 - batch["terminal"]) * soft_v
        q = self._twin(self.q1, self.q2, batch["obs"], batch["action"])
        critic_loss = (0.5 * (q - y[:, None]).square()).mean(dim=0).sum()
        action, log_prob = self._sample(batch["obs"], eps)
        q_pi = self._twin(self.q1, self.q2, batch["obs"], action)
        actor_loss = (alpha.detach() * log_prob - q_pi.min(dim=-1).values).mean()
        alpha_loss = -(alpha * (log_prob.detach() + cfg.target_entropy)).mean()
        return critic_loss, actor_loss, alpha_loss, log_prob

    def update(self, batch: dict, eps_next=None, eps=None) -> dict:
        """One simultaneous SAC step (critic, actor, temperature), then Polyak averaging."""
        torch = self.torch
        cfg = self.cfg
        b = batch["obs"].shape[0]
        if eps_next is None:
            eps_next = torch.randn(b, self.act_dim, device=self.device)
        if eps is None:
            eps = torch.randn(b, self.act_dim, device=self.device)
        bf16 = self.cfg.matmul_dtype == "bfloat16"
        with torch.autocast(self.device, dtype=torch.bfloat16, enabled=bf16):
            c_loss, a_loss, t_loss, log_prob = self.losses(batch, eps_next, eps)
        c_grads = torch.autograd.grad(c_loss, self.critic_params)
        a_grads = torch.autograd.grad(a_loss, self.actor_params)
        (t_grad,) = torch.autograd.grad(t_loss, [self.log_alpha])
        for params, grads, opt in (
            (self.critic_params, c_grads, self.critic_opt),
            (self.actor_params, a_grads, self.actor_opt),
            ([self.log_alpha], (t_grad,), self.alpha_opt),
        ):
            for p, g in zip(params, grads, strict=True):
                p.grad = g
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=True)
            opt.step()
        with torch.no_grad():  # theta_bar <- theta_bar + tau (theta - theta_bar)
            torch._foreach_lerp_(self.target_params, self.critic_params, cfg.tau)
        return {
            "critic_loss": c_loss.detach(),
            "actor_loss": a_loss.detach(),
            "alpha_loss": t_loss.detach(),
            "entropy": -log_prob.detach().mean(),
        }

    def run(self, batches: dict, n: int) -> float:
        """``n`` updates over the first ``n`` of the stacked numpy ``batches``; seconds."""
        torch = self.torch
        tb = {
            k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device) for k, v in batches.items()
        }
        count = next(iter(tb.values())).shape[0]
        self._sync()
        t = time.perf_counter()
        for i in range(n):
            m = self.update({k: v[i % count] for k, v in tb.items()})
        self._sync()
        dt = time.perf_counter() - t
        self.last_critic_loss = float(m["critic_loss"])
        return dt

    def _sync(self) -> None:
        if self.device == "cuda":
            self.torch.cuda.synchronize()
