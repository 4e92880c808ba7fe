"""An opt-in compiled gradient step (``agent.compile = true``): ``Agent.learn``'s whole update,
hand-written backward, gradient clipping, Adam and the soft target update, as one function under
``torch.compile``.

An eager step is a few hundred small PyTorch ops, and on CPU their dispatch costs more than
their arithmetic (``bench/train_floor.py``); compiled, the elementwise work runs as a few fused
C++ kernels (Inductor) and the matrix products stay MKL's. The numbers are the same algorithm's
but not the same floats: the fused kernels round in their own order (Adam's update, the loss's
reductions, the noisy weights), so a compiled run drifts from the eager run of its seed, as any
two float orders do (the shipped Improved agent, seed 0: losses differ in the 7th digit from
episode 10, the trajectories from episode 44, ~1,100 env steps in). ``tests/test_compiled.py``
checks 12 steps against the eager ones to float tolerance, resuming from a checkpoint, and
``train()``. The default stays eager, whose runs are the recorded ones.

What it covers: single-seed :class:`~uavnav.agents.variants.Agent` networks that are
``HandGrad`` chains (all SPEC 3 networks), MSE or Huber, with or without the Double target,
smoothed loss, clipping, soft or hard target updates (the hard copy stays eager, every C
steps). The encoder runs eagerly before it (it is NumPy for ``local``). Needs a C++ compiler at
run time (Inductor's); the first step compiles for a few seconds (Inductor caches it on disk).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from uavnav.agents.handgrad import HandGrad
from uavnav.agents.optim import init_adam_state, share_steps

BETAS = (0.9, 0.999)  # LeanAdam's defaults, as Agent builds it
ADAM_EPS = 1e-8


def _layer_tensors(hand: HandGrad) -> list[tuple[torch.Tensor, ...]]:
    """Per layer: ``(w, b)`` for a plain layer, ``(mu_w, mu_b, sigma_w, sigma_b, eps_w, eps_b)``
    for a noisy one (its buffers: the current noise, read at each call)."""
    out = []
    for a in hand.chain:
        m = a.layer
        if a.noisy:
            out.append(
                (
                    m.weight_mu,
                    m.bias_mu,
                    m.weight_sigma,
                    m.bias_sigma,
                    m.weight_epsilon,
                    m.bias_epsilon,
                )
            )
        else:
            out.append((m.weight, m.bias))
    return out


class CompiledLearn:
    """``Agent.learn``'s update as one compiled call. Build it from an agent; call it with the
    encoded features and the batch. It reads and writes the agent's own tensors (parameters,
    Adam's moments and step counts, the target network, the noise buffers), so checkpoints,
    ``state_dict`` and the eager path see the same state."""

    def __init__(self, agent) -> None:
        if agent._hand is None:
            raise ValueError("agent.compile: the network is not an affine chain (HandGrad)")
        self.agent = agent
        online, target = agent._hand
        self._structure = [(a.relu, a.residual, a.noisy) for a in online.chain]
        self._online = _layer_tensors(online)
        self._target = _layer_tensors(target)
        if any(a.noisy and not a.layer.training for a in online.chain):
            raise ValueError("agent.compile: noisy layers must be in training mode")
        trained = agent._trained_params
        index = {id(p): i for i, p in enumerate(trained)}
        # where each layer's gradients go in the trained-parameter list (None: frozen)
        self._slots = []
        for tensors, (_, _, noisy) in zip(self._online, self._structure, strict=True):
            names = tensors[:4] if noisy else tensors[:2]
            self._slots.append(tuple(index.get(id(t)) for t in names))
        self._trained = trained
        self._soft_target = agent._soft_target
        self._lr = torch.zeros(())
        self._alpha = torch.ones(())
        self._scale = torch.ones(())
        self._bc1 = torch.ones(())
        self._bc2_sqrt = torch.ones(())
        self._kept: tuple | None = None
        # the update replaces optimizer.step(); mark it as the step wrapper does, or the lr
        # scheduler warns that it runs before any optimizer step
        agent.optimizer._opt_called = True
        self._fn: Callable = torch.compile(self._step, fullgraph=True, dynamic=False)

    def reset(self) -> None:
        """Forget the optimiser-state lists (after ``optimizer.load_state_dict`` replaced them)."""
        self._kept = None

    def _states(self) -> tuple[list, list, list, torch.Tensor | None]:
        """Adam's ``exp_avg``, ``exp_avg_sq`` and ``step`` lists for the trained parameters
        (created as Adam creates them), and the counter their steps share."""
        if self._kept is None:
            opt = self.agent.optimizer
            states = [init_adam_state(opt.state[p], p) for p in self._trained]
            counter = share_steps(states)
            self._kept = (
                [s["exp_avg"] for s in states],
                [s["exp_avg_sq"] for s in states],
                [s["step"] for s in states],
                counter,
            )
        return self._kept

    @torch.no_grad()
    def __call__(self, now, nxt, batch) -> torch.Tensor:
        """One update; returns the raw loss (a 0-dim tensor)."""
        agent = self.agent
        _, actions, rewards, _, terminated = batch
        avgs, sqs, steps, counter = self._states()
        if counter is not None:
            counter.add_(1)
        else:
            torch._foreach_add_(steps, 1)
        step = float(steps[0])
        self._lr.fill_(agent.optimizer.param_groups[0]["lr"])
        self._alpha.fill_(agent.alpha if agent.noisy else 1.0)
        self._scale.fill_(1.0 if agent.smoothed is None else agent.smoothed.grad_scale)
        self._bc1.fill_(1.0 - BETAS[0] ** step)
        self._bc2_sqrt.fill_((1.0 - BETAS[1] ** step) ** 0.5)
        return self._fn(
            self._online,
            self._target,
            self._trained,
            avgs,
            sqs,
            self._soft_target,
            now,
            nxt,
            actions,
            rewards,
            terminated,
            self._lr,
            self._alpha,
            self._scale,
            self._bc1,
            self._bc2_sqrt,
        )

    def _weights(self, layers, alpha):
        out = []
        for tensors, (_, _, noisy) in zip(layers, self._structure, strict=True):
            if noisy:
                mu_w, mu_b, s_w, s_b, e_w, e_b = tensors
                out.append((mu_w + alpha * s_w * e_w, mu_b + alpha * s_b * e_b))
            else:
                out.append(tensors)
        return out

    def _forward(self, weights, h, tape=None):
        for (w, b), (relu, residual, _) in zip(weights, self._structure, strict=True):
            z = torch.addmm(b, h, w.t())
            out = torch.relu(z) if relu else z
            if tape is not None:
                tape.append((h, out))
            h = h + out if residual else out
        return h

    def _step(
        self,
        online,
        target,
        params,
        avgs,
        sqs,
        soft_target,
        now,
        nxt,
        actions,
        rewards,
        terminated,
        lr,
        alpha,
        scale,
        bc1,
        bc2_sqrt,
    ):
        cfg = self.agent.cfg  # its fields are constants of the compiled graph
        weights = self._weights(online, alpha)
        tape: list = []
        q = self._forward(weights, now, tape)
        q_next = self._forward(self._weights(target, alpha), nxt)
        if cfg.double:
            best = self._forward(weights, nxt).argmax(-1, keepdim=True)
            bootstrap = q_next.gather(-1, best).squeeze(-1)
        else:
            bootstrap = q_next.amax(-1)
        y = rewards + cfg.gamma * (1.0 - terminated) * bootstrap
        index = actions.long().unsqueeze(-1)
        diff = q.gather(-1, index).squeeze(-1) - y
        n = diff.shape[0]
        if cfg.loss == "mse":
            loss = (diff * diff).mean()
            grad_sa = diff * (2.0 / n)
        else:  # huber, delta 1
            small = diff.abs() < 1.0
            loss = torch.where(small, 0.5 * diff * diff, diff.abs() - 0.5).mean()
            grad_sa = diff.clamp(-1.0, 1.0) * (1.0 / n)
        grad = torch.zeros_like(q).scatter_add(-1, index, (grad_sa * scale).unsqueeze(-1))
        grads: list = [None] * len(params)
        for k in range(len(self._structure) - 1, -1, -1):
            relu, residual, noisy = self._structure[k]
            h, out = tape[k]
            g = grad * (out > 0) if relu else grad
            grad_w, grad_b = g.t().mm(h), g.sum(0)
            if k > 0:
                grad_h = g.mm(weights[k][0])
                grad = grad + grad_h if residual else grad_h
            slots = self._slots[k]
            found = [grad_w, grad_b]
            if noisy:
                e_w, e_b = online[k][4], online[k][5]
                found += [grad_w * (e_w * alpha), grad_b * (e_b * alpha)]
            for slot, value in zip(slots, found, strict=True):
                if slot is not None:
                    grads[slot] = value
        if cfg.grad_clip > 0:
            total = torch.stack([torch.linalg.vector_norm(g) for g in grads]).norm()
            coef = (cfg.grad_clip / (total + 1e-6)).clamp(max=1.0)
            grads = [g * coef for g in grads]
        for p, g, m, v in zip(params, grads, avgs, sqs, strict=True):
            m.lerp_(g, 1.0 - BETAS[0])
            v.mul_(BETAS[1]).addcmul_(g, g, value=1.0 - BETAS[1])
            denom = v.sqrt() / bc2_sqrt + ADAM_EPS
            p.sub_((lr / bc1) * m / denom)
        if cfg.target_update == "soft":
            for t, p in zip(soft_target, params, strict=True):
                t.lerp_(p, cfg.tau)
        return loss
