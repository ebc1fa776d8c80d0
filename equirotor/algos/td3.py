"""TD3 (Fujimoto et al. 2018) for K agents: monolithic (K = 1), modular CTDE or DTDE (K = 2).

Per agent i: a deterministic actor pi_i (sees only its own observation o_i), its own reward r_i and
twin critics Q_i1, Q_i2 (one ensemble of 2 members).

Critic input:
    CTDE (and mono): the joint observation s = concat_j o_j and joint action a = concat_j a_j
        (agent order of ``problem.agents``) for every agent's critics. Since all K twin critics then
        share one input, they are stacked as one ensemble of 2K members (``td3.stack_critics``):
        members (2i, 2i+1) are agent i's twins. Ensemble members have independent parameters,
        AdamW is elementwise and the grad-norm clip is applied per agent's members (below), so the
        stacked model is numerically the same as K separate twin critics, just one matmul per layer.
    DTDE: Q_i(o_i, a_i) only; targets use agent i's own target actor.

Targets (per agent i, using every agent's target actor and target smoothing):
    a'_j = clip(pi'_j(o'_j) + clip(N(0, 0.2^2), -0.5, 0.5))
    y_i  = r_i + gamma (1 - terminated) min(Q'_i1, Q'_i2)(s', a')
Bootstrapping masks only on termination (crash), never on truncation (time limit / segment cut):
``next_obs`` is the true successor state even on rows the env auto-reset.

Actor update every ``policy_delay`` critic updates: agent i's loss replaces only its own action in
the joint action (the others come from the replay batch),
    L_i = -mean_b Q_i1(s_b, (a_b with a_i := pi_i(o_i,b))) + L_reg,i          (regularizers.py)
then Polyak averaging of all targets (tau = 0.005).

Clipping respects the symmetry of each action field (``clip_action``): "vec" fields (the
translational tau, rotated by SO(2)) are clipped radially to norm <= bound, invariant / odd fields
per component, so noise and clipping commute with the group action.

Exploration: Gaussian noise with std decayed linearly 0.3 -> 0.05 (schedules.exploration_noise);
before ``learning_starts`` env steps, uniform random actions (vec fields uniform in the unit ball).
Optimisers: AdamW per actor and per critic module, lr from SGDR (schedules.lr_schedules) at each
gradient step, grad-norm clip ``grad_clip`` per agent's parameters.
"""
from __future__ import annotations

import functools

import numpy as np
import torch

from ..envs.layout import act_layout
from ..nets.squash import layout_pieces
from .base import (OffPolicyAlgorithm, ProblemSpec, build_twin_q_critics, centralised_critics, frozen_copy,
                   make_adamw, random_actions, register_algorithm, seeded_init)
from .optim import clip_grad_norm, clip_member_groups
from .buffer import Batch
from .regularizers import RegWeights, regularized_actions
from .schedules import exploration_noise, lr_schedules, set_lr

__all__ = ["TD3", "clip_action", "build_networks"]


@functools.lru_cache(maxsize=None)
def _clip_plan(agent: str) -> tuple:
    """((is_vec, start, stop), ...) covering the action of ``agent`` in order, scalar runs merged."""
    return layout_pieces(act_layout(agent))


def clip_action(agent: str, a: torch.Tensor, bound: float = 1.0) -> torch.Tensor:
    """Clip (B, act_dim) actions of ``agent``: "vec" fields radially to norm <= bound, others to
    [-bound, bound] per component (equivariant: commutes with rotations of vec fields and sign flips)."""
    plan = _clip_plan(agent)
    if len(plan) == 1 and not plan[0][0]:
        return a.clamp(-bound, bound)
    out = []
    for vec, lo, hi in plan:
        v = a[:, lo:hi]
        if vec:
            n = v.norm(dim=1, keepdim=True)
            out.append(v * torch.clamp(bound / n.clamp_min(1e-12), max=1.0))
        else:
            out.append(v.clamp(-bound, bound))
    return torch.cat(out, 1)


def build_networks(problem: ProblemSpec, config, seed: int):
    """Actors {agent: module} and critics (list of (module, [(agent, member_rows)])) for TD3.

    Built with a forked, seeded global torch RNG so that initialisation depends on ``seed`` only and
    leaves the caller's global RNG untouched.
    """
    from ..nets import build_actor

    fw, fam = problem.framework, config.net
    centralised = centralised_critics(problem, config)
    with seeded_init(seed):
        actors = {a: build_actor(fw, a, fam, hidden=config.actor_hidden) for a in problem.agents}
        critics = build_twin_q_critics(problem, config, centralised, stack=config.td3.stack_critics)
    return actors, critics, centralised


@register_algorithm("td3")
class TD3(OffPolicyAlgorithm):
    actor_kind = "deterministic"

    def __init__(self, problem: ProblemSpec, config, seed: int, device="cpu"):
        super().__init__(problem, config, seed, device)
        c, t = config, config.td3
        self.gamma, self.tau, self.policy_delay = c.gamma, t.tau, t.policy_delay
        self.target_noise, self.target_noise_clip = t.target_noise, t.target_noise_clip
        self.batch_size, self.grad_clip, self.learning_starts = c.batch_size, c.grad_clip, c.learning_starts
        self.reg = RegWeights.from_config(c)
        self.noise = exploration_noise(c)
        self.actor_lr, self.critic_lr = lr_schedules(c)

        actors, critics, self.centralised = build_networks(problem, c, seed)
        self.actor = {a: m.to(self.device) for a, m in actors.items()}
        self.actor_target = {a: frozen_copy(m) for a, m in self.actor.items()}
        self._init_critics(critics, c, cached_targets=self.actor_target.values())
        # one AdamW over all actors (elementwise, same lr: identical to one per actor, one step call);
        # the grad-norm clip is per agent (actor) / per agent's members (critic)
        self.actor_opt = make_adamw([p for a in self.agents for p in self.actor[a].parameters()], c.actor_lr,
                                c.weight_decay)
        self.hover = {a: torch.as_tensor(problem.hover_action[a], device=self.device) for a in self.agents}
        self._init_replay(c)
        self.actor_updates = 0
        # parameter lists cached once (module traversal costs more than the tiny matmuls here)
        self._actor_params = {a: list(m.parameters()) for a, m in self.actor.items()}
        self._all_actor_params = [p for a in self.agents for p in self._actor_params[a]]
        self._critic_params = [list(m.parameters()) for m, _ in self.critics]
        pairs = [(self.actor[a], self.actor_target[a]) for a in self.agents]
        pairs += [(m, t) for (m, _), t in zip(self.critics, self.critic_targets)]
        self._polyak_src = [p for m, _ in pairs for p in m.parameters()]
        self._polyak_dst = [p for _, t in pairs for p in t.parameters()]

    # ---- acting --------------------------------------------------------------------------------
    def actors(self) -> dict:
        return dict(self.actor)

    @torch.no_grad()
    def act(self, obs: dict, explore: bool) -> dict:
        self._check_obs(obs)
        o = self._obs_tensors(obs)
        n = next(iter(o.values())).shape[0]
        if explore and self.env_steps < self.learning_starts:
            return {a: random_actions(a, n, self.torch_gen).numpy() for a in self.agents}
        out = {}
        sigma = self.noise(self.env_steps)
        for a in self.agents:
            act = self.actor[a](o[a])
            if explore:
                act = clip_action(a, act + sigma * torch.randn(act.shape, generator=self.torch_gen).to(act.device))
            out[a] = act.cpu().numpy().astype(np.float32, copy=False)
        return out

    def target_values(self, batch: Batch) -> list:
        """TD targets y, one (E, B) tensor per critic module (row r = target of the agent owning member r)."""
        with torch.no_grad():
            next_act = {}
            for a in self.agents:
                pa = self.actor_target[a](batch.next_obs[a])
                eps = torch.randn(pa.shape, generator=self.torch_gen).to(pa.device) * self.target_noise
                next_act[a] = clip_action(a, pa + clip_action(a, eps, self.target_noise_clip))
            not_done = 1.0 - batch.terminated
            ys = []
            for (net, members), tnet in zip(self.critics, self.critic_targets):
                q = tnet(*self._critic_inputs(members, batch.next_obs, next_act))  # (E, B)
                k = len(members)  # members are the consecutive twin pairs (0, 1), (2, 3), ...
                q_min = q.view(k, 2, -1).amin(dim=1)                              # (k, B)
                r = torch.stack([batch.rew[agent] for agent, _ in members])       # (k, B)
                ys.append((r + self.gamma * not_done * q_min).repeat_interleave(2, dim=0))
        return ys

    def gradient_step(self, env_steps: int, log: bool = True) -> dict:
        """One critic update (and, every policy_delay, one actor + target update) on a fresh batch.
        ``log=False`` skips the float conversions of the logs (all but the last step of an update)."""
        batch = self.buffer.sample(self.batch_size, self.torch_gen)
        logs = {}
        clr = self.critic_lr(env_steps)
        ys = self.target_values(batch)
        for (net, members), opt, y, params in zip(self.critics, self.critic_opt, ys, self._critic_params):
            set_lr(opt, clr)
            q = net(*self._critic_inputs(members, batch.obs, batch.act))
            # sum over members of per-member MSE: each member's gradient is its own TD3 loss's
            per_member = (q - y).pow(2).mean(dim=1)
            loss = per_member.sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            clip_member_groups(params, [m for _, m in members], self.grad_clip)
            opt.step()
            if log:
                pm = per_member.detach().view(-1, 2).mean(1).tolist()
                qm = q.detach().view(len(members), 2, -1)[:, 0].mean(1).tolist()
                for i, (agent, _) in enumerate(members):
                    logs[f"critic_loss/{agent}"] = pm[i]
                    logs[f"q/{agent}"] = qm[i]
        self.grad_steps += 1
        if self.grad_steps % self.policy_delay == 0:
            actor_logs = self.actor_step(batch, env_steps)
            if log:
                logs.update(actor_logs)
            self._polyak()
        if log:
            logs["lr/critic"] = clr
            logs["expl_noise"] = self.noise(env_steps)
        return logs

    def actor_loss(self, batch: Batch) -> tuple[dict, dict]:
        """{agent: loss tensor} (Q term + regularisers) and float logs, for the current batch."""
        new_act, regs, logs = {}, {}, {}
        for a in self.agents:
            new_act[a], regs[a], terms = regularized_actions(
                self.actor[a], batch.obs[a], batch.next_obs[a], self.hover[a], self.reg, self.torch_gen)
            for k, v in terms.items():
                logs[f"reg_{k}/{a}"] = v
        losses = {}
        for net, members in self.critics:
            if self.centralised:
                obs = self._joint(batch.obs)
                E = net_ensemble(members)
                acts = []
                for agent, (m1, m2) in members:
                    joint_i = self._joint({b: (new_act[b] if b == agent else batch.act[b]) for b in self.agents})
                    acts += [joint_i, joint_i]
                # member rows follow the agents' order, so stacking gives one (E, B, act) input
                q = net(obs.expand(E, *obs.shape), torch.stack(acts, 0))
            else:
                agent = members[0][0]
                q = net(batch.obs[agent], new_act[agent])
            for agent, (m1, _) in members:
                losses[agent] = -q[m1].mean() + regs[agent]
                logs[f"actor_q/{agent}"] = float(q[m1].detach().mean())
        return losses, logs

    def actor_step(self, batch: Batch, env_steps: int) -> dict:
        alr = self.actor_lr(env_steps)
        losses, logs = self.actor_loss(batch)
        total = sum(losses.values())
        self.actor_opt.zero_grad(set_to_none=True)
        # gradients w.r.t. the actors only: the critics' .grad stay untouched (and are not computed)
        total.backward(inputs=self._all_actor_params)
        for a in self.agents:
            clip_grad_norm(self._actor_params[a], self.grad_clip)
            logs[f"actor_loss/{a}"] = float(losses[a].detach())
        set_lr(self.actor_opt, alr)
        self.actor_opt.step()
        self.actor_updates += 1
        logs["lr/actor"] = alr
        return logs

    @torch.no_grad()
    def _polyak(self) -> None:
        torch._foreach_lerp_(self._polyak_dst, self._polyak_src, self.tau)

    # ---- checkpointing -------------------------------------------------------------------------
    def _algo_state(self) -> dict:
        return {
            "actor": {a: m.state_dict() for a, m in self.actor.items()},
            "actor_target": {a: m.state_dict() for a, m in self.actor_target.items()},
            "critic": [m.state_dict() for m, _ in self.critics],
            "critic_target": [m.state_dict() for m in self.critic_targets],
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": [o.state_dict() for o in self.critic_opt],
            "buffer": self.buffer.state_dict(),
            "credit": self.credit.state_dict(),
            "counted": int(self._counted),
            "actor_updates": int(self.actor_updates),
        }

    def _load_algo_state(self, s: dict) -> None:
        if len(s["critic"]) != len(self.critics):
            raise ValueError(
                f"checkpoint has {len(s['critic'])} critic modules, this TD3 has {len(self.critics)} "
                "(td3.stack_critics / ctde differ?)")
        for a in self.agents:
            self.actor[a].load_state_dict(s["actor"][a])
            self.actor_target[a].load_state_dict(s["actor_target"][a])
        self.actor_opt.load_state_dict(s["actor_opt"])
        for (m, _), t, o, sm, st, so in zip(self.critics, self.critic_targets, self.critic_opt,
                                            s["critic"], s["critic_target"], s["critic_opt"]):
            m.load_state_dict(sm)
            t.load_state_dict(st)
            o.load_state_dict(so)
        self.buffer.load_state_dict(s["buffer"])
        self.credit.load_state_dict(s["credit"])
        self._counted = int(s["counted"])
        self.actor_updates = int(s["actor_updates"])


def net_ensemble(members) -> int:
    return 2 * len(members)


