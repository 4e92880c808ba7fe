"""An opt-in compiled gradient step (``agent.compile = true``): ``Agent.learn``'s (and
``EnsembleAgent.learn``'s) whole update, hand-written backward, gradient clipping, Adam and the
soft target update, under ``torch.compile``.

An eager step is a few hundred small PyTorch ops, and on CPU their dispatch costs more than
their arithmetic (``bench/train_floor.py``); compiled, the elementwise work runs as a few fused
C++ kernels (Inductor) and the matrix products stay MKL's. In a stacked step, where the
features start with the ``local`` encoder's one-hot cell block (all shipped agents: 225 of the
first layer's 251 inputs), the first layer reads that block as a row lookup, ``W[:, cell]``,
and its weight gradient as a scatter-add, instead of multiplying by the 224 zeros.

The numbers are the same algorithm's but not the same floats: the fused kernels and the
lookup add in their own order, so a compiled run drifts from the eager run of its seed, as any
two float orders do (the shipped Improved agent, seed 0: losses differ in the 7th digit from
episode 10, the trajectories from episode 44, ~1,100 env steps in). ``tests/test_compiled.py``
checks 12 steps against the eager ones to float tolerance, single-seed and stacked (with
members dropped on the way), resuming from a checkpoint, ``train()`` and ``train_seeds()``.
The default stays eager, whose runs are the recorded ones.

What it covers: single-seed :class:`~uavnav.agents.variants.Agent` and stacked
:class:`~uavnav.agents.ensemble.EnsembleAgent` networks that are ``HandGrad`` chains (all
SPEC 3 networks), MSE or Huber, with or without the Double target, smoothed loss, clipping
(per member when stacked), soft or hard target updates (the hard copy stays eager, every C
steps). Acting is compiled too (:meth:`CompiledLearn.q_values`: the online network's
Q-values for one observation per member), except a single seed's plain network, whose eager
act is as fast. A stacked step with the lookup reads the ``local`` encoder's features off the
observations inside the graph (``LocalView.cell`` and ``LocalView.rest``); otherwise the encoder
runs eagerly before it (NumPy for ``local``). The noise draws and the schedules stay eager.
Needs a C++ compiler at run time (Inductor's). The first step compiles: ~35 s for the stacked
Improved agent's three graphs (act, gradients, update) with a cold cache on a 2-core AMD EPYC,
~4 s once Inductor has cached them on disk. Each new member count compiles them
again (the second count gets graphs for any count, one member its own), so the stacked
trainer keeps a finished seed in the ensemble unless the rest of the run repays the compile
(:meth:`CompiledLearn.compile_cost`, ``train_batched._drop_pays``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from uavnav.agents.encoders import LocalView
from uavnav.agents.handgrad import HandGrad
from uavnav.agents.optim import share_steps

BETAS = (0.9, 0.999)  # LeanAdam's defaults, as Agent builds it
ADAM_EPS = 1e-8


def _one_hot_encoder(net: torch.nn.Module) -> LocalView | None:
    """``net``'s encoder where its features start with a one-hot block (the UAV cell of the
    ``local`` encoder), else None."""
    encoder = getattr(net, "encoder", None)
    return encoder if type(encoder) is LocalView else None


def _layer_tensors(hand: HandGrad) -> list[tuple[torch.Tensor, ...]]:
    """Per layer: ``(w, b)`` for a plain layer, ``(mu_w, mu_b, sigma_w, sigma_b, eps_w, eps_b)``
    for a noisy one (its buffers: the current noise, read at each call). The parameters as
    they are: a stacked step's first call makes detached views of them."""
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


def _compile(fn: Callable, dynamic: bool | None) -> Callable:
    """``torch.compile`` of one whole graph, without Inductor's per-call checks of the inputs'
    sizes and strides (Dynamo's guards already check them before the graph runs; learn(),
    S = 5, 8 alternating rounds: Improved 3,379 -> 3,301 us, dqn 1,627 -> 1,593 us)."""
    return torch.compile(fn, fullgraph=True, dynamic=dynamic, options={"size_asserts": False})


class CompiledLearn:
    """``Agent.learn``'s (or ``EnsembleAgent.learn``'s) update as one compiled call. Build it
    from an agent; call it with the encoded features and the batch. It reads and writes the
    agent's own tensors (parameters, Adam's moments and step counts, the target network, the
    noise buffers), so checkpoints, ``state_dict`` and the eager path see the same state.

    A stacked agent's tensors carry a leading member axis ``S``: the chain runs as ``bmm``,
    each member has its own loss, ``alpha`` and gradient clipping, and a change of ``S``
    (members dropped) compiles the step for the new size once."""

    def __init__(self, agent) -> None:
        if agent._hand is None:
            raise ValueError("agent.compile: the network is not an affine chain (HandGrad)")
        self.agent = agent
        online, target = agent._hand
        self.stacked = online.stacked
        # a stacked first layer reads a one-hot block as a row lookup (its product with the
        # block). Measured (learn, S = 5, best of 6 rounds): dqn 2.40 -> 2.13 ms, Improved
        # 4.26 -> 3.92 ms; for one seed the lookup lost to MKL's [64, 251] product (dqn 491 ->
        # 552 us). Acting reads the block as a lookup for one seed too (_act_q)
        self._act_encoder = _one_hot_encoder(agent.online)
        self._encoder = self._act_encoder if self.stacked else None
        self._one_hot = 0 if self._encoder is None else self._encoder.grid_size**2
        # with the lookup, the graph also reads the other features off the observations, so
        # the caller skips the encoder (True: call with ``now = nxt = None``)
        self.encodes = bool(self._one_hot)
        self._structure = [(a.relu, a.residual, a.noisy) for a in online.chain]
        if any(a.noisy and not a.layer.training for a in online.chain):
            raise ValueError("agent.compile: noisy layers must be in training mode")
        trained = agent._trained_params
        index = {id(p): i for i, p in enumerate(trained)}
        # where each layer's gradients go in the trained-parameter list (None: frozen)
        self._slots = []
        for tensors, (_, _, noisy) in zip(_layer_tensors(online), self._structure, strict=True):
            names = tensors[:4] if noisy else tensors[:2]
            self._slots.append(tuple(index.get(id(t)) for t in names))
        self._trained = trained
        self._soft_target = agent._soft_target
        self._lr = torch.zeros(())
        self._scale = torch.ones(())
        self._bc1 = torch.ones(())
        self._bc2_sqrt = torch.ones(())
        # the graphs' inputs, built by the first call: the layers' tensors and the trained and
        # soft-target parameters
        self._online: list | None = None
        self._target: list | None = None
        self._params: list | None = None
        self._soft: list | None = None
        self._kept: tuple | None = None
        self._alpha_kept: tuple | None = None  # (the alphas, their tensor)
        # the update replaces optimizer.step(); mark it as the step wrapper does, or the lr
        # scheduler warns that it runs before any optimizer step
        agent.optimizer._opt_called = True
        # one compiled entry per network structure and member count: more than Dynamo's
        # default of 8 in a process that trains several agents, each dropping members
        torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
        if self.stacked:
            # two graphs: fused into one, Inductor's C++ backend fails on the shipped Improved
            # and NoisyNet configs (a KeyError in its outer-loop fusion, torch 2.13), and dqn,
            # which compiles, is no faster (1,676 against 1,642 us). The member count falls as
            # seeds finish: the second count compiles a graph for any count (automatic dynamic
            # shapes), so S = 5 to 1 takes 3 compiles
            self._grad_fn = _compile(self._gradients, dynamic=None)
            self._update_fn = _compile(self._update, dynamic=None)
        else:  # one graph: learn(), best of 6 rounds, dqn 444 against 489 us in two graphs,
            # noisy_dqn 700 against 810 us
            self._fn = _compile(self._step, dynamic=False)
        # the eager act of a single plain network is a few MKL calls on the parameters
        # (48 against 53 us compiled); the others build their noisy weights at every act
        self.acts = self.stacked or any(noisy for _, _, noisy in self._structure)
        self._act_fn = _compile(self._act_q, dynamic=None if self.stacked else False)
        # seconds spent in the first act and the first update at each member count: their
        # compiles (see compile_cost)
        self.compile_seconds: dict[int, float] = {}
        self._compiled_for: dict[str, set[int]] = {"act": set(), "learn": set()}

    def _first_call(self, kind: str, fn: Callable, *args):
        """``fn(*args)``, timed into :attr:`compile_seconds` when it is ``kind``'s first call at
        this member count (the call that compiles)."""
        n = self.agent.n_members if self.stacked else 1
        seen = self._compiled_for[kind]
        if n in seen:
            return fn(*args)
        start = time.perf_counter()
        out = fn(*args)
        seen.add(n)
        self.compile_seconds[n] = self.compile_seconds.get(n, 0.0) + time.perf_counter() - start
        return out

    def compile_cost(self, n_members: int) -> float:
        """An estimate of the seconds that acting and learning with ``n_members`` members would
        spend compiling first: 0 for a count already compiled, or any count of 2 or more once
        two such counts are (Dynamo's automatic dynamic shapes: the second count compiled a
        graph for any count); otherwise the most a count has taken so far (0 before any)."""
        done = self._compiled_for["act"] & self._compiled_for["learn"]
        if n_members in done or (n_members >= 2 and len({n for n in done if n >= 2}) >= 2):
            return 0.0
        return max(self.compile_seconds.values(), default=0.0)

    def reset(self) -> None:
        """Forget the tensors read from the agent (after ``load_state_dict`` replaced the
        optimiser's state, or ``select_members`` the members' tensors)."""
        self._online = self._target = self._params = self._soft = self._kept = None

    def _states(self) -> tuple[list, list, list, torch.Tensor | None]:
        """Adam's ``exp_avg``, ``exp_avg_sq`` and ``step`` lists for the trained parameters
        (created as the optimiser creates them), and the counter their steps share."""
        if self._kept is None:
            states = [self.agent.optimizer.state_of(p) for p in self._trained]
            counter = share_steps(states)
            self._kept = (
                [s["exp_avg"] for s in states],
                [s["exp_avg_sq"] for s in states],
                [s["step"] for s in states],
                counter,
            )
        return self._kept

    def _alpha(self) -> torch.Tensor:
        """The noise scale: a 0-dim tensor, or ``[S]`` for a stacked agent (1 without noise);
        made again only when the agent's alphas change (acting and learning read it every
        step, and alpha stays put for long stretches)."""
        agent = self.agent
        if not self.stacked:
            value = agent.alpha if agent.noisy else 1.0
        else:
            value = list(agent.alpha) if agent.noisy else [1.0] * agent.n_members
        if self._alpha_kept is None or self._alpha_kept[0] != value:
            self._alpha_kept = (value, torch.tensor(value))
        return self._alpha_kept[1]

    def _bind(self) -> None:
        """Read the agent's tensors, once (until :meth:`reset`)."""
        if self._online is not None:
            return
        # stacked: detached views (the same storage; Dynamo keeps the shapes of nn.Parameters
        # static, which would recompile at every change of member count)
        view = (lambda t: t.detach()) if self.stacked else (lambda t: t)  # noqa: E731
        self._online, self._target = (
            [tuple(view(t) for t in layer) for layer in _layer_tensors(h)] for h in self.agent._hand
        )
        self._params = [view(p) for p in self._trained]
        self._soft = [view(t) for t in self._soft_target]

    @torch.no_grad()
    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """The online network's Q-values for acting: ``obs`` ``[1, obs_dim]`` (``[S, 1,
        obs_dim]`` stacked), the raw observations."""
        self._bind()
        return self._first_call("act", self._act_fn, self._online, obs, self._alpha())

    def _act_q(self, online, obs, alpha):
        alpha_w, alpha_b = self._alphas(alpha)
        encoder = self._act_encoder
        layers = zip(online, self._structure, strict=True)
        h = self.agent.online.encode(obs) if encoder is None else None
        for k, (tensors, (relu, residual, noisy)) in enumerate(layers):
            if k == 0 and encoder is not None:
                z = self._act_lookup(tensors, noisy, alpha_w, alpha_b, obs)
            else:
                w, b = self._layer(tensors, noisy, alpha_w, alpha_b)
                z = self._act_affine(w, b, h, noisy and not (k == 1 and encoder is not None))
            out = torch.relu(z) if relu else z
            h = h + out if residual else out
        return h

    def _act_lookup(self, tensors, noisy, alpha_w, alpha_b, obs):
        """The first layer of one row per member, its features read off the observation:
        ``W x = W[:, cell] + W[:, rest] x_rest`` (the parts of a noisy weight built from the
        same parts of mu, sigma and eps)."""
        encoder = self._act_encoder
        n = encoder.grid_size**2
        cell = encoder.cell(obs)
        at = cell.view(*cell.shape[:-1], 1, 1).expand(*tensors[0].shape[:-1], 1)
        column, b = self._layer(tensors, noisy, alpha_w, alpha_b, lambda t: t.gather(-1, at))
        w, _ = self._layer(tensors, noisy, alpha_w, alpha_b, lambda t: t[..., n:])
        return self._affine(w, b, encoder.rest(obs)) + column.transpose(-2, -1)

    def _act_affine(self, w, b, h, fused):
        """``_affine`` of one row (``h``: ``[..., 1, in]``), or with ``fused`` as a product
        and a sum: Inductor then builds a noisy weight inside the sum's kernel, not in a
        buffer of its own. Not for the layer after a one-hot lookup: Inductor inlines the
        lookup into the sum and recomputes it for every output (noisy_dqn's act, S = 5: 410
        against 256 us with the product)."""
        if not fused:
            return self._affine(w, b, h)
        return ((w * h).sum(-1) + b).unsqueeze(-2)

    @torch.no_grad()
    def __call__(self, now, nxt, batch) -> torch.Tensor:
        """One update; returns the raw loss (0-dim, or ``[S]`` for a stacked agent)."""
        agent = self.agent
        obs, actions, rewards, next_obs, terminated = batch
        self._bind()
        avgs, sqs, steps, counter = self._states()
        if counter is not None:
            counter.add_(1)
        else:
            torch._foreach_add_(steps, 1)
        step = float(steps[0].reshape(-1)[0])  # every parameter (and member) takes every step
        self._lr.fill_(agent.optimizer.param_groups[0]["lr"])
        self._scale.fill_(1.0 if agent.smoothed is None else agent.smoothed.grad_scale)
        self._bc1.fill_(1.0 - BETAS[0] ** step)
        self._bc2_sqrt.fill_((1.0 - BETAS[1] ** step) ** 0.5)
        batch_in = (now, nxt, obs, next_obs, actions, rewards, terminated, self._alpha())
        update_in = (avgs, sqs, self._soft, self._lr, self._bc1, self._bc2_sqrt)
        if not self.stacked:
            args = (self._online, self._target, batch_in, self._scale, self._params, update_in)
            return self._first_call("learn", self._fn, *args)
        return self._first_call("learn", self._stacked_step, batch_in, update_in)

    def _stacked_step(self, batch_in, update_in):
        loss, grads, coef = self._grad_fn(self._online, self._target, *batch_in, self._scale)
        self._update_fn(self._params, grads, coef, *update_in)
        return loss

    def _step(self, online, target, batch_in, scale, params, update_in):
        """:meth:`_gradients`, then :meth:`_update`: one seed's step as one graph."""
        loss, grads, coef = self._gradients(online, target, *batch_in, scale)
        self._update(params, grads, coef, *update_in)
        return loss

    def _alphas(self, alpha):
        """``alpha`` shaped for a weight and a bias (each member's, when stacked)."""
        if self.stacked:  # each member's alpha on its weight [S, out, in] and bias [S, out]
            return alpha.view(-1, 1, 1), alpha.view(-1, 1)
        return alpha, alpha

    @staticmethod
    def _layer(tensors, noisy, alpha_w, alpha_b, pick=None):
        """A layer's ``(weight, bias)``: ``mu + alpha sigma eps`` for a noisy one. ``pick``
        selects part of the weight, from each of mu, sigma and eps (so that only that part is
        computed)."""
        pick = pick or (lambda t: t)
        if not noisy:
            return pick(tensors[0]), tensors[1]
        mu_w, mu_b, s_w, s_b, e_w, e_b = tensors
        return pick(mu_w) + alpha_w * pick(s_w) * pick(e_w), mu_b + alpha_b * s_b * e_b

    def _weights(self, layers, alpha):
        alpha_w, alpha_b = self._alphas(alpha)
        out = [
            self._layer(tensors, noisy, alpha_w, alpha_b)
            for tensors, (_, _, noisy) in zip(layers, self._structure, strict=True)
        ]
        return out, alpha_w, alpha_b

    def _affine(self, w, b, h):
        if self.stacked:  # the bias added in the next fused kernel: baddbmm first copies it
            # into the output (learn(), S = 5: dqn 2,027 -> 1,917 us, Improved 3,779 -> 3,697)
            return torch.bmm(h, w.transpose(-2, -1)) + b.unsqueeze(1)
        return torch.addmm(b, h, w.t())

    def _inputs(self, features, obs):
        """The first layer's input: the features, or ``(cell, the other columns)`` read off the
        observation where they start with the one-hot block (``cell``: the index of its 1, as
        the encoder finds it; an argmax over the block would be recomputed by every element of
        the fused kernels that read it)."""
        if not self._one_hot:
            return features
        return self._encoder.cell(obs), self._encoder.rest(obs)

    def _forward(self, weights, h, tape=None):
        layers = zip(weights, self._structure, strict=True)
        for k, ((w, b), (relu, residual, _)) in enumerate(layers):
            if k == 0 and self._one_hot:
                # W x = W[:, cell] + W[:, rest] x_rest: the same sum without the zero terms
                cell, rest = h
                wt = w.transpose(-2, -1)
                rows = wt.gather(-2, cell.unsqueeze(-1).expand(*cell.shape, wt.shape[-1]))
                z = self._affine(w[..., self._one_hot :], b, rest) + rows
            else:
                z = self._affine(w, b, h)
            out = torch.relu(z) if relu else z
            if tape is not None:
                tape.append((h, out))
            h = h + out if residual else out
        return h

    def _clip_coef(self, grads, max_norm):
        """``clip_grad_norm``'s factor for ``grads`` (0-dim), or each member's (``[S]``)."""
        if not self.stacked:
            total = torch.stack([torch.linalg.vector_norm(g) for g in grads]).norm()
        else:
            norms = [torch.linalg.vector_norm(g.flatten(1), dim=1) for g in grads]
            total = torch.linalg.vector_norm(torch.stack(norms, 1), dim=1)
        return (max_norm / (total + 1e-6)).clamp(max=1.0)

    def _gradients(
        self,
        online,
        target,
        now,
        nxt,
        obs,
        next_obs,
        actions,
        rewards,
        terminated,
        alpha,
        scale,
    ):
        """``(loss, each trained parameter's gradient, the clipping factor)``."""
        cfg = self.agent.cfg  # its fields are constants of the compiled graph
        now, nxt = self._inputs(now, obs), self._inputs(nxt, next_obs)
        weights, alpha_w, alpha_b = self._weights(online, alpha)
        tape: list = []
        q = self._forward(weights, now, tape)
        q_next = self._forward(self._weights(target, alpha)[0], nxt)
        if cfg.double:
            best = self._forward(weights, nxt).argmax(-1, keepdim=True)
            bootstrap = q_next.gather(-1, best).squeeze(-1)
        else:
            bootstrap = q_next.amax(-1)
        y = rewards + cfg.gamma * (1.0 - terminated) * bootstrap
        index = actions.long().unsqueeze(-1)
        diff = q.gather(-1, index).squeeze(-1) - y  # [B], or [S, B]
        n = diff.shape[-1]
        if cfg.loss == "mse":
            loss = (diff * diff).mean(-1)
            grad_sa = diff * (2.0 / n)
        else:  # huber, delta 1
            small = diff.abs() < 1.0
            loss = torch.where(small, 0.5 * diff * diff, diff.abs() - 0.5).mean(-1)
            grad_sa = diff.clamp(-1.0, 1.0) * (1.0 / n)
        grad = torch.zeros_like(q).scatter_add(-1, index, (grad_sa * scale).unsqueeze(-1))
        grads: list = [None] * len(self._trained)
        for k in range(len(self._structure) - 1, -1, -1):
            relu, residual, noisy = self._structure[k]
            h, out = tape[k]
            g = grad * (out > 0) if relu else grad
            if k == 0 and self._one_hot:
                cell, rest = h
                # the one-hot block's columns: each row's gradient added at its cell
                lookup = g.new_zeros(*g.shape[:-2], self._one_hot, g.shape[-1]).scatter_add(
                    -2, cell.unsqueeze(-1).expand_as(g), g
                )
                grad_w = torch.cat((lookup.transpose(-2, -1), g.transpose(-2, -1) @ rest), -1)
            else:
                grad_w = g.transpose(-2, -1) @ h
            grad_b = g.sum(-2)
            if k > 0:
                grad_h = g @ weights[k][0]
                grad = grad + grad_h if residual else grad_h
            found = [grad_w, grad_b]
            if noisy:
                e_w, e_b = online[k][4], online[k][5]
                found += [grad_w * (e_w * alpha_w), grad_b * (e_b * alpha_b)]
            for slot, value in zip(self._slots[k], found, strict=True):
                if slot is not None:
                    grads[slot] = value
        if cfg.grad_clip > 0:
            return loss, grads, self._clip_coef(grads, cfg.grad_clip)
        return loss, grads, None

    def _update(self, params, grads, coef, avgs, sqs, soft_target, lr, bc1, bc2_sqrt):
        """Adam on the (clipped) gradients, then the soft target update, in place."""
        cfg = self.agent.cfg
        for p, g, m, v in zip(params, grads, avgs, sqs, strict=True):
            if coef is not None:
                g = g * (coef.view(-1, *([1] * (g.dim() - 1))) if self.stacked else coef)
            m.lerp_(g, 1.0 - BETAS[0])
            v.mul_(BETAS[1]).addcmul_(g, g, value=1.0 - BETAS[1])
            denom = v.sqrt() / bc2_sqrt + ADAM_EPS
            p.sub_((lr / bc1) * m / denom)
        if cfg.target_update == "soft":
            for t, p in zip(soft_target, params, strict=True):
                t.lerp_(p, cfg.tau)
