"""What compiling a whole gradient step would save (issue 5, "what limits the remaining gap").

    .venv/bin/python bench/compile_probe.py [--steps 1000]

The agents run eager PyTorch, and a step is a few hundred small ops whose dispatch, more than
their arithmetic, sets its time (``bench/train_floor.py``). This probe writes two learn steps
as one plain function each, on tensors of benchmark 2's shapes (raw 97-wide vector, batch 64,
one torch thread): ``dqn`` (MLP 2 x 128, max target, MSE) and ``improved`` (2 x 128 features,
two residual noisy blocks at a noise scale, linear head, Double target, Huber, soft update),
each with its hand-written backward, gradient clipping and Adam, and times it eager and under
``torch.compile(fullgraph=True)`` (Inductor's C++ kernels for the elementwise work, the GEMMs
left to MKL). It is a measurement of the plain function, not the agents' code path; their
opt-in ``agent.compile`` compiles their own step (``uavnav.agents.compiled``), which rounds
differently from the eager default in the same way (fused elementwise kernels, their own
reduction order).
Prints the compile time, then eager and compiled us per step (median of 3 rounds each, after
warm-up), and the ratios last.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

B, IN, H, A = 64, 97, 128, 5
POOL = 4096  # replay rows the batches are drawn from
RESIDUAL = (2, 3)  # the Improved chain's residual noisy blocks (layers 0-1 features, 4 head)


def _init(shapes: list[tuple[int, ...]], g: torch.Generator) -> list[torch.Tensor]:
    return [torch.randn(s, generator=g) * 0.05 for s in shapes]


def _adam_clip(params, grads, avgs, sqs, lr, bc1, bc2) -> torch.Tensor:
    """Clip the gradients' global norm to 10, then one Adam step (bias corrections given)."""
    total = torch.stack([g.norm() for g in grads]).norm()
    coef = (10.0 / (total + 1e-6)).clamp(max=1.0)
    for p, g, m, v in zip(params, grads, avgs, sqs, strict=True):
        g = g * coef
        m.mul_(0.9).add_(g, alpha=0.1)
        v.mul_(0.999).addcmul_(g, g, value=0.001)
        p.sub_(lr * (m / bc1) / ((v / bc2).sqrt() + 1e-8))
    return total


def dqn_step(params, target, avgs, sqs, obs, act, rew, nxt, done, lr, bc1, bc2, alpha):
    """MLP 2 x 128, ``y = r + 0.99 (1 - d) max_a Q_target``, MSE, backward by hand."""
    w1, b1, w2, b2, w3, b3 = params
    x1 = torch.addmm(b1, obs, w1.t())
    h1 = torch.relu(x1)
    x2 = torch.addmm(b2, h1, w2.t())
    h2 = torch.relu(x2)
    q = torch.addmm(b3, h2, w3.t())
    t1, c1, t2, c2, t3, c3 = target
    t = torch.relu(torch.addmm(c1, nxt, t1.t()))
    t = torch.relu(torch.addmm(c2, t, t2.t()))
    y = rew + 0.99 * (1 - done) * torch.addmm(c3, t, t3.t()).amax(1)
    grad_sa = (q.gather(1, act[:, None])[:, 0] - y) * (2.0 / B)
    g3 = torch.zeros_like(q).scatter_(1, act[:, None], grad_sa[:, None])
    g2 = (g3 @ w3) * (x2 > 0)
    g1 = (g2 @ w2) * (x1 > 0)
    grads = [g1.t() @ obs, g1.sum(0), g2.t() @ h1, g2.sum(0), g3.t() @ h2, g3.sum(0)]
    return _adam_clip(params, grads, avgs, sqs, lr, bc1, bc2)


def _improved_weights(p, eps, alpha):
    w1, b1, w2, b2, m1, s1, bm1, bs1, m2, s2, bm2, bs2, w5, b5 = p
    n1 = (m1 + alpha * s1 * eps[0], bm1 + alpha * bs1 * eps[1])
    n2 = (m2 + alpha * s2 * eps[2], bm2 + alpha * bs2 * eps[3])
    return [(w1, b1), (w2, b2), n1, n2, (w5, b5)]


def _improved_forward(ws, x, tape=None):
    for k, (w, b) in enumerate(ws):
        z = torch.addmm(b, x, w.t())
        if k == len(ws) - 1:
            if tape is not None:
                tape.append((x, None))
            return z
        out = torch.relu(z)
        if tape is not None:
            tape.append((x, out))
        x = x + out if k in RESIDUAL else out
    raise AssertionError("unreachable")


def improved_step(params, target, avgs, sqs, obs, act, rew, nxt, done, lr, bc1, bc2, alpha):
    """The Improved network at noise scale ``alpha``, Double target, Huber, soft update."""
    params, eps = params[:14], params[14:]  # 14 trained tensors; the noise rides along
    target, teps = target[:14], target[14:]
    ws = _improved_weights(params, eps, alpha)
    tape: list = []
    q = _improved_forward(ws, obs, tape)
    best = _improved_forward(ws, nxt).argmax(1, keepdim=True)
    q_t = _improved_forward(_improved_weights(target, teps, alpha), nxt).gather(1, best)[:, 0]
    y = rew + 0.99 * (1 - done) * q_t
    grad_sa = (q.gather(1, act[:, None])[:, 0] - y).clamp(-1.0, 1.0) * (1.0 / B)
    g = torch.zeros_like(q).scatter_(1, act[:, None], grad_sa[:, None])
    layer_grads = [None] * len(ws)
    for k in range(len(ws) - 1, -1, -1):
        x, out = tape[k]
        gk = g if out is None else g * (out > 0)
        layer_grads[k] = (gk.t() @ x, gk.sum(0))
        if k:
            gx = gk @ ws[k][0]
            g = g + gx if k in RESIDUAL else gx
    (gw1, gb1), (gw2, gb2), (gn1, gc1), (gn2, gc2), (gw5, gb5) = layer_grads
    grads = [gw1, gb1, gw2, gb2, gn1, gn1 * eps[0] * alpha, gc1, gc1 * eps[1] * alpha]
    grads += [gn2, gn2 * eps[2] * alpha, gc2, gc2 * eps[3] * alpha, gw5, gb5]
    total = _adam_clip(params, grads, avgs, sqs, lr, bc1, bc2)
    torch._foreach_lerp_(target, params, 0.005)
    return total


def _state(name: str, g: torch.Generator) -> tuple[list, list, list, list]:
    if name == "dqn":
        shapes = [(H, IN), (H,), (H, H), (H,), (A, H), (A,)]
        params = _init(shapes, g)
        extra: list[torch.Tensor] = []
    else:
        shapes = [(H, IN), (H,), (H, H), (H,)]
        shapes += [(H, H), (H, H), (H,), (H,)] * 2 + [(A, H), (A,)]
        params = _init(shapes, g)
        extra = [torch.randn(s, generator=g) for s in [(H, H), (H,), (H, H), (H,)]]
    avgs = [torch.zeros_like(p) for p in params]
    sqs = [torch.zeros_like(p) for p in params]
    target = [p.clone() for p in params]
    return params + extra, target + [e.clone() for e in extra], avgs, sqs


def time_step(step, name: str, steps: int) -> tuple[float, float]:
    """(us per call: median of 3 rounds, seconds the first 20 calls took)."""
    g = torch.Generator().manual_seed(0)
    params, target, avgs, sqs = _state(name, g)
    obs, nxt = torch.rand(POOL, IN, generator=g), torch.rand(POOL, IN, generator=g)
    act = torch.randint(0, A, (POOL,), generator=g)
    rew, done = torch.randn(POOL, generator=g), (torch.rand(POOL, generator=g) < 0.05).float()
    scalars = [torch.tensor(v) for v in (1e-4, 0.5, 0.5, 0.7)]  # lr, bias corrections, alpha
    rows = torch.randint(0, POOL, (64, B), generator=g)
    batches = [(obs[i], act[i], rew[i], nxt[i], done[i]) for i in rows]

    def call(k: int) -> None:
        step(params, target, avgs, sqs, *batches[k % len(batches)], *scalars)

    start = time.perf_counter()
    for k in range(20):
        call(k)
    first = time.perf_counter() - start
    rounds = []
    for _ in range(3):
        start = time.perf_counter()
        for k in range(steps):
            call(k)
        rounds.append((time.perf_counter() - start) / steps * 1e6)
    return float(np.median(rounds)), first


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="calls per timing round")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    ratios = []
    for name, fn in (("dqn", dqn_step), ("improved", improved_step)):
        eager, _ = time_step(fn, name, args.steps)
        compiled, first = time_step(torch.compile(fn, fullgraph=True), name, args.steps)
        print(
            f"{name:>9}: eager {eager:6,.0f} us/step, compiled {compiled:6,.0f} us/step"
            f" (first 20 calls, compiling included: {first:.1f} s)",
            flush=True,
        )
        ratios.append(f"{name} {eager / compiled:.2f}x")
    print("compiled over eager, same function: " + "; ".join(ratios))


if __name__ == "__main__":
    main()
