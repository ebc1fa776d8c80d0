"""PPO (Schulman et al. 2017) with GAE for K agents: monolithic (K = 1), modular CTDE or DTDE (K = 2).

Per agent i: a squashed-Gaussian actor pi_i (sees only o_i; nets' ``build_stochastic_actor`` with a
state-independent, invariant log-std parameter per std slot, so the policy is equivariant as a
distribution), its own reward r_i and its own state-value critic V_i:
    CTDE (and mono): V_i(s) of the joint observation s = concat_j o_j (agent order);
    DTDE: V_i(o_i).
Each agent's V is its own module (no stacking: PPO's update is not the hot path).

Collection. ``act(obs, explore=True)`` samples u ~ N(mu(o), sigma^2), a = squash(u), and caches
what ``record`` stores: the observations, the pre-squash sample u, log pi(a | o) and V(s). A rollout
holds T = ceil(ppo.horizon / N) vector-env steps of N vehicles (N = problem.num_envs), i.e.
T N >= horizon vehicle-steps, the smallest whole number of vector steps that reaches the horizon
(horizon 7000 with N = 8: T = 875, exactly 7000; N = 16: T = 438, 7008). ``update`` learns once the
rollout is full and returns {} otherwise. PPO ignores ``learning_starts``: it never acts randomly.

GAE (``compute_gae``), per agent, per row n (vehicle) and time step t, with the true successor
observation o'_t (``next_obs``: the env's final observation on rows that ended):
    delta_t = r_t + gamma (1 - term_t) V(o'_t) - V(o_t)
    A_t     = delta_t + gamma lambda (1 - term_t)(1 - trunc_t) A_{t+1},   A_T = 0
    R_t     = A_t + V(o_t)      (value target)
so a time-limit truncation bootstraps from V of the true final observation, a termination does not,
and no advantage leaks from the next episode into the one that ended (the recursion is cut on either
kind of end). V(o'_t) is evaluated for every row at update time with the same (not yet updated)
critic; at the rollout's last step it is the ordinary bootstrap of an unfinished episode.

Update: ``ppo.epochs`` (20) passes over the T N rows, each a fresh permutation (``self.torch_gen``)
split into max(1, floor(T N / minibatch_size)) nearly equal minibatches, so every row is used once
per epoch and minibatches hold minibatch_size..2 minibatch_size - 1 rows (7000 rows: 54 of 129-130;
a rollout smaller than one minibatch is a single minibatch).
Per agent and minibatch, with ratio rho = exp(logp_new - logp_old) and advantages standardised per
minibatch and agent (``ppo.normalize_advantages``; mean 0, std 1 with an 1e-8 guard):
    L_pi = -mean min(rho A, clip(rho, 1 - eps, 1 + eps) A)                   eps = ppo.clip (0.2)
    L_H  = -ppo.entropy_coef * mean H[N(mu, sigma)]  (1e-2; the exact entropy of the pre-squash Gaussian;
           the squashed entropy has no closed form, and with a state-independent sigma this is a
           function of log sigma only)
    L_V  = ppo.value_coef * mean (V(s) - R)^2    (0.5; optionally clipped around the old value by
           ppo.value_clip)
    L_reg = regularizers (temporal, spatial, magnitude) on the deterministic action squash(mu(o)),
           with o' the stored true successor
The actor (L_pi + L_H + L_reg) and critic (L_V) of each agent have their own AdamW optimiser, with
decoupled weight decay ``ppo.l2`` (1e-4) standing in for the L2 penalty (config.py: "L2 penalty (AdamW
weight decay)"), learning rates from SGDR at the env-step count of the update, and a grad-norm clip
``grad_clip`` (100) per module. Since AdamW is invariant to a constant scale of the loss, value_coef
only acts through the grad clip; it is kept for parity with the usual shared-loss formulation.
Per minibatch and agent one actor trunk pass on concat(o, o', o + eps) gives the new log-prob of the
stored u, the entropy and the three regularisers. Generator stream (``self.torch_gen``): in act(),
the action samples (per agent); per epoch, the permutation; per minibatch, the spatial noise eps
(per agent). With ``ppo.target_kl`` the epoch loop stops after the first epoch whose mean approximate KL
(mean (rho - 1) - log rho, max over agents) exceeds it.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..nets import build_critic
from .base import Algorithm, ProblemSpec, load_module_states, make_adamw, module_states, register_algorithm
from .optim import clip_grad_norm, set_grads
from .regularizers import regularizer_terms, spatial_noise
from .schedules import set_lr

__all__ = ["PPO", "compute_gae", "rollout_length", "squashed_log_prob"]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def squashed_log_prob(squash, u: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log pi(squash(u)) (...,) of pre-squash samples u (..., d) under N(mu, diag exp(log_std)^2):
    the density ``StochasticActor.log_prob`` computes (tested), from an already evaluated (mu, log_std)."""
    z = (u - mu) * torch.exp(-log_std)
    return -0.5 * (z * z).sum(-1) - log_std.sum(-1) - u.shape[-1] * _HALF_LOG_2PI - squash.log_det(u)


def rollout_length(horizon: int, num_envs: int) -> int:
    """Vector-env steps per rollout: ceil(horizon / num_envs) (>= 1)."""
    if int(horizon) < 1 or int(num_envs) < 1:
        raise ValueError(f"horizon and num_envs must be >= 1, got {horizon}, {num_envs}")
    return max(1, -(-int(horizon) // int(num_envs)))


def compute_gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
                terminated: torch.Tensor, truncated: torch.Tensor, gamma: float, lam: float):
    """Generalised advantage estimation over a (T, N) rollout (see the module docstring).

    Args:
        rewards, values, next_values: (..., T, N): r_t, V(o_t), V(o'_t) with o'_t the true successor.
        terminated, truncated: (T, N) bool or 0/1 (broadcast over leading axes).
    Returns:
        (advantages, returns), both (..., T, N).
    """
    if rewards.shape != values.shape or rewards.shape != next_values.shape:
        raise ValueError(f"rewards, values, next_values must share one shape, got "
                         f"{tuple(rewards.shape)}, {tuple(values.shape)}, {tuple(next_values.shape)}")
    T = rewards.shape[-2]
    term = terminated.to(rewards.dtype)
    cont = (1.0 - term) * (1.0 - truncated.to(rewards.dtype))   # the episode goes on after step t
    delta = rewards + gamma * (1.0 - term) * next_values - values
    adv = torch.empty_like(rewards)
    last = torch.zeros_like(rewards[..., 0, :])
    for t in range(T - 1, -1, -1):
        last = delta[..., t, :] + gamma * lam * cont[t] * last
        adv[..., t, :] = last
    return adv, adv + values


@register_algorithm("ppo")
class PPO(Algorithm):
    actor_kind = "stochastic"
    off_policy = False
    state_dependent_std = False

    def __init__(self, problem: ProblemSpec, config, seed: int, device="cpu"):
        super().__init__(problem, config, seed, device)
        p = config.ppo
        self.lam, self.clip = p.gae_lambda, p.clip
        self.epochs, self.minibatch_size = p.epochs, p.minibatch_size
        self.entropy_coef, self.value_coef, self.value_clip = p.entropy_coef, p.value_coef, p.value_clip
        self.normalize_advantages, self.target_kl = p.normalize_advantages, p.target_kl

        actors, critics, self.centralised = self.build_networks(problem, config, seed)
        self._init_actors(actors, p.l2)
        self.critic = {a: m.to(self.device) for a, m in critics.items()}
        self._critic_params = {a: list(m.parameters()) for a, m in self.critic.items()}
        self.critic_opt = {a: make_adamw(self._critic_params[a], config.critic_lr, p.l2) for a in self.agents}
        self._params = [p for a in self.agents for p in self._actor_params[a] + self._critic_params[a]]

        self.num_envs = problem.num_envs
        self.T = rollout_length(p.horizon, self.num_envs)
        self.t = 0                 # vector-env steps stored in the current rollout
        self.updates = 0           # completed rollout updates
        self._pending = None       # what act(explore=True) computed for the next record()
        self._alloc_rollout()

    @classmethod
    def make_critics(cls, problem: ProblemSpec, config, centralised: bool):
        """{agent: V critic}: of the joint observation when centralised, of o_i otherwise."""

        return {a: build_critic(problem.framework, config.critic_family, agent=a, kind="v", centralised=centralised,
                                ensemble=None, hidden=config.critic_hidden, norm=config.critic_norm)
                for a in problem.agents}

    def _alloc_rollout(self) -> None:
        T, N, dev = self.T, self.num_envs, self.device
        z = lambda *shape: torch.zeros((T, N) + shape, dtype=torch.float32, device=dev)  # noqa: E731
        od, ad = self.problem.obs_dims, self.problem.act_dims
        self.roll = {
            "obs": {a: z(od[a]) for a in self.agents},
            "next_obs": {a: z(od[a]) for a in self.agents},
            "u": {a: z(ad[a]) for a in self.agents},
            "logp": {a: z() for a in self.agents},
            "value": {a: z() for a in self.agents},
            "rew": {a: z() for a in self.agents},
            "terminated": z(),
            "truncated": z(),
        }

    # ---- acting --------------------------------------------------------------------------------
    def _value_input(self, a: str, obs: dict) -> torch.Tensor:
        if self.centralised:
            return torch.cat([obs[b] for b in self.agents], dim=-1)
        return obs[a]

    @torch.no_grad()
    def act(self, obs: dict, explore: bool) -> dict:
        self._check_obs(obs)
        o = self._obs_tensors(obs)
        if not explore:
            return {a: self.actor[a](o[a]).cpu().numpy().astype(np.float32, copy=False) for a in self.agents}
        out, u, logp, value = {}, {}, {}, {}
        for a in self.agents:
            act, logp[a], u[a] = self.actor[a].sample(o[a], generator=self.torch_gen)
            value[a] = self.critic[a](self._value_input(a, o))
            out[a] = act.cpu().numpy().astype(np.float32, copy=False)
        self._pending = {"obs": o, "u": u, "logp": logp, "value": value, "act": out}
        return out

    def record(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        pend = self._pending
        if pend is None:
            raise ValueError("PPO.record needs a preceding act(obs, explore=True) for the same step "
                             "(it stores that call's log-probabilities, values and samples)")
        term = np.asarray(terminated).reshape(-1)
        trunc = np.asarray(truncated).reshape(-1)
        if term.shape != (self.num_envs,) or trunc.shape != (self.num_envs,):
            raise ValueError(f"terminated and truncated must have shape ({self.num_envs},) "
                             f"(problem.num_envs), got {term.shape} and {trunc.shape}")
        for a in self.agents:
            if actions[a] is not pend["act"][a] and not np.array_equal(np.asarray(actions[a]), pend["act"][a]):
                raise ValueError(f"PPO.record: actions[{a!r}] differ from what the preceding act() returned")
        t, r = self.t, self.roll
        nxt = self._obs_tensors(next_obs)
        for a in self.agents:
            r["obs"][a][t] = pend["obs"][a]
            r["next_obs"][a][t] = nxt[a]
            r["u"][a][t] = pend["u"][a]
            r["logp"][a][t] = pend["logp"][a]
            r["value"][a][t] = pend["value"][a]
            r["rew"][a][t] = torch.as_tensor(np.asarray(rewards[a], dtype=np.float32).reshape(-1))
        r["terminated"][t] = torch.as_tensor(term.astype(np.float32))
        r["truncated"][t] = torch.as_tensor(trunc.astype(np.float32))
        self.t += 1
        self.env_steps += self.num_envs
        self._pending = None

    # ---- learning ------------------------------------------------------------------------------
    def update(self, env_steps: int) -> dict:
        if self.t < self.T:
            return {}
        logs = self.learn(int(env_steps))
        self.t = 0
        self.updates += 1
        return logs

    @torch.no_grad()
    def advantages(self) -> tuple[dict, dict]:
        """({agent: A (T, N)}, {agent: R (T, N)}) of the full rollout (compute_gae, V(o') re-evaluated)."""
        r, T, N = self.roll, self.T, self.num_envs
        flat_next = {a: r["next_obs"][a].reshape(T * N, -1) for a in self.agents}
        adv, ret = {}, {}
        for a in self.agents:
            next_v = self.critic[a](self._value_input(a, flat_next)).reshape(T, N)
            adv[a], ret[a] = compute_gae(r["rew"][a], r["value"][a], next_v, r["terminated"], r["truncated"],
                                         self.gamma, self.lam)
        return adv, ret

    def learn(self, env_steps: int) -> dict:
        """PPO update on the full rollout (see the module docstring); returns logs of the last minibatch
        plus per-update means."""
        adv, ret = self.advantages()
        r, M = self.roll, self.T * self.num_envs
        flat = lambda x: x.reshape(M, *x.shape[2:])  # noqa: E731
        data = {
            "obs": {a: flat(r["obs"][a]) for a in self.agents},
            "next_obs": {a: flat(r["next_obs"][a]) for a in self.agents},
            "u": {a: flat(r["u"][a]) for a in self.agents},
            "logp": {a: flat(r["logp"][a]) for a in self.agents},
            "value": {a: flat(r["value"][a]) for a in self.agents},
            "adv": {a: flat(adv[a]) for a in self.agents},
            "ret": {a: flat(ret[a]) for a in self.agents},
        }
        alr, clr = self.actor_lr(env_steps), self.critic_lr(env_steps)
        for a in self.agents:
            set_lr(self.actor_opt[a], alr)
            set_lr(self.critic_opt[a], clr)
        n_mb = max(1, M // self.minibatch_size)
        logs: dict = {}
        epochs_done = 0
        for _ in range(self.epochs):
            perm = torch.randperm(M, generator=self.torch_gen).to(self.device)
            kl_sum = {a: 0.0 for a in self.agents}
            for idx in torch.tensor_split(perm, n_mb):
                mb_logs = self.minibatch_step(data, idx)
                for a in self.agents:
                    kl_sum[a] += mb_logs[f"approx_kl/{a}"]
                logs = mb_logs
            epochs_done += 1
            if self.target_kl is not None and max(kl_sum.values()) / n_mb > self.target_kl:
                break
        logs["epochs"] = float(epochs_done)
        logs["lr/actor"], logs["lr/critic"] = alr, clr
        for a in self.agents:
            logs[f"rollout_reward/{a}"] = float(r["rew"][a].mean())
            v, R = data["value"][a], data["ret"][a]
            var = float(R.var())
            logs[f"explained_var/{a}"] = float(1.0 - (R - v).var() / var) if var > 0 else math.nan
            logs[f"std/{a}"] = float(self.actor[a].log_std.detach().exp().mean())
        return logs

    def minibatch_losses(self, data: dict, idx: torch.Tensor) -> tuple[dict, dict]:
        """Loss terms on rows ``idx`` of the flat rollout: ({agent: {"pg", "entropy", "value", "reg",
        "total"} scalar tensors}, float logs). total = pg - entropy_coef entropy + reg + value_coef value.
        Draws the spatial-regulariser noise (per agent, agent order) from ``self.torch_gen``."""
        parts, logs = {}, {}
        obs = {a: data["obs"][a][idx] for a in self.agents}
        for a in self.agents:
            actor, o = self.actor[a], obs[a]
            B = o.shape[0]
            # one trunk pass for o, o' and o + eps: the new log-prob, the entropy and the regularisers
            eps = spatial_noise(o, self.reg.spatial_std, self.torch_gen)
            mu, log_std = actor.distribution(torch.cat([o, data["next_obs"][a][idx], o + eps], 0))
            mean = actor.squash(mu)
            terms = regularizer_terms(mean[:B], mean[B:2 * B], mean[2 * B:], self.hover[a], self.reg.reduction)
            reg = self.reg.combine(terms)
            logp = squashed_log_prob(actor.squash, data["u"][a][idx], mu[:B], log_std[:B])
            log_ratio = logp - data["logp"][a][idx]
            ratio = log_ratio.exp()
            A = data["adv"][a][idx]
            if self.normalize_advantages and A.numel() > 1:
                A = (A - A.mean()) / (A.std() + 1e-8)
            pg = -torch.minimum(ratio * A, ratio.clamp(1.0 - self.clip, 1.0 + self.clip) * A).mean()
            ent = (log_std[:B].sum(-1) + mu.shape[-1] * (0.5 + _HALF_LOG_2PI)).mean()   # Gaussian entropy
            v = self.critic[a](self._value_input(a, obs))
            R = data["ret"][a][idx]
            v_err = (v - R).pow(2)
            if self.value_clip is not None:
                v_old = data["value"][a][idx]
                v_c = v_old + (v - v_old).clamp(-self.value_clip, self.value_clip)
                v_err = torch.maximum(v_err, (v_c - R).pow(2))
            v_loss = v_err.mean()
            parts[a] = {"pg": pg, "entropy": ent, "value": v_loss, "reg": reg,
                        "total": pg - self.entropy_coef * ent + reg + self.value_coef * v_loss}
            with torch.no_grad():
                logs[f"approx_kl/{a}"] = float(((ratio - 1.0) - log_ratio).mean())
                logs[f"clip_frac/{a}"] = float(((ratio - 1.0).abs() > self.clip).float().mean())
            logs[f"pg_loss/{a}"] = float(pg.detach())
            logs[f"value_loss/{a}"] = float(v_loss.detach())
            logs[f"entropy/{a}"] = float(ent.detach())
            for k, val in terms.items():
                logs[f"reg_{k}/{a}"] = float(val.detach())
        return parts, logs

    def minibatch_step(self, data: dict, idx: torch.Tensor) -> dict:
        """One gradient step of every agent's actor and critic on rows ``idx`` of the flat rollout."""
        parts, logs = self.minibatch_losses(data, idx)
        total = sum(p["total"] for p in parts.values())   # agent i's terms involve only its own networks
        set_grads(total, self._params)
        for a in self.agents:
            clip_grad_norm(self._actor_params[a], self.grad_clip)
            clip_grad_norm(self._critic_params[a], self.grad_clip)
            self.actor_opt[a].step()
            self.critic_opt[a].step()
        self.grad_steps += 1
        return logs

    # ---- checkpointing: the actors (Algorithm), the V critics and the partial rollout ------------
    def _algo_state(self) -> dict:
        t = self.t
        roll = {k: ({a: x[:t].clone() for a, x in v.items()} if isinstance(v, dict) else v[:t].clone())
                for k, v in self.roll.items()}
        return {
            **super()._algo_state(),
            "critic": module_states(self.critic), "critic_opt": module_states(self.critic_opt),
            "rollout": roll, "t": int(t), "T": int(self.T), "num_envs": int(self.num_envs),
            "updates": int(self.updates),
        }

    def _load_algo_state(self, s: dict) -> None:
        if int(s["T"]) != self.T or int(s["num_envs"]) != self.num_envs:
            raise ValueError(f"checkpoint rollout is {s['T']} steps x {s['num_envs']} envs, this PPO has "
                             f"{self.T} x {self.num_envs} (ppo.horizon / num_envs differ?)")
        super()._load_algo_state(s)
        load_module_states(self.critic, s["critic"])
        load_module_states(self.critic_opt, s["critic_opt"])
        t = int(s["t"])
        for k, v in s["rollout"].items():
            if isinstance(v, dict):
                for a, x in v.items():
                    self.roll[k][a][:t] = x
            else:
                self.roll[k][:t] = v
        self.t = t
        self.updates = int(s["updates"])
        self._pending = None
