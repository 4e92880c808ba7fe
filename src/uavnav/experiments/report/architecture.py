"""Fig. 2: the network of an agent config as a layer table (output shapes, parameter counts).

matplotlib is imported when the figure is drawn: the command line loads this module.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from uavnav.agents.networks import NoisyResidualBlock
from uavnav.agents.noisy import NoisyLinear
from uavnav.agents.variants import make_network
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.experiments.report.load import label


@dataclass(frozen=True)
class Layer:
    name: str
    kind: str
    shape: str
    params: int | None
    """Learnable parameters of the module itself (None: a container, counted in its rows)."""
    note: str
    depth: int


def layer_table(cfg) -> tuple[list[Layer], int, int]:
    """The rows of Fig. 2 for the agent config ``cfg.agent``: ``(layers, total learnable
    parameters, observation size)``, output shapes found by one forward pass of a batch."""
    env = UAVNavEnv(config=cfg.env)
    obs_dim, n_actions = env.observation_space.shape[0], int(env.action_space.n)
    net = make_network(cfg.agent, obs_dim, n_actions, cfg.env.grid_size)
    net.eval()
    shapes: dict[str, tuple[int, ...]] = {}

    def recorder(name: str):
        def hook(_module, _inputs, output) -> None:  # returns None: the output is unchanged
            shapes.setdefault(name, tuple(output.shape))

        return hook

    hooks = [
        module.register_forward_hook(recorder(name)) for name, module in net.named_modules() if name
    ]
    with torch.no_grad():
        net(torch.zeros(1, obs_dim))
    for hook in hooks:
        hook.remove()

    def shape(name: str) -> str:
        s = shapes.get(name)
        return "[B, " + ", ".join(str(d) for d in s[1:]) + "]" if s else ""

    layers = [
        Layer(
            "input",
            "state vector s_n",
            f"[B, {obs_dim}]",
            None,
            f"UAV position, {cfg.env.n_random + len(env.fixed_obstacles)} obstacle cells, signal"
            if cfg.env.obs_mode == "paper"
            else f"obs_mode {cfg.env.obs_mode}",
            0,
        )
    ]
    for name, module in net.named_modules():
        if not name or isinstance(module, nn.Sequential):
            continue
        depth = sum(1 for part in name.split(".") if not part.isdigit()) - 1
        own = sum(p.numel() for p in module.parameters(recurse=False) if p.requires_grad)
        leaf = not any(True for _ in module.children())
        kind = type(module).__name__
        if isinstance(module, (nn.Linear, NoisyLinear)):
            kind += f"({module.in_features}, {module.out_features})"
        layers.append(
            Layer(name, kind, shape(name), own if leaf else None, _layer_note(module), depth)
        )
    total = sum(p.numel() for p in net.parameters() if p.requires_grad)
    return layers, total, obs_dim


def _layer_note(module) -> str:
    if isinstance(module, NoisyResidualBlock):
        return "h + ReLU(NoisyLinear(h))" if module.residual else "ReLU(NoisyLinear(h))"
    if isinstance(module, NoisyLinear):
        if module.weight_sigma.requires_grad:
            return "learnable μ and σ; noise scaled by α"
        return "learnable μ, fixed σ; noise scaled by α"
    return ""


def figure_architecture(cfg, path: Path, source: str) -> tuple[Path, list[Layer], int]:
    """Fig. 2: an agent's network as a layer table (shapes, parameter counts)."""
    import matplotlib.pyplot as plt

    from uavnav.experiments.plots import save_figure

    layers, total, _ = layer_table(cfg)
    rows = [
        [
            "    " * layer.depth + layer.name,
            layer.kind,
            layer.shape,
            f"{layer.params:,}" if layer.params is not None else "",
            layer.note,
        ]
        for layer in layers
    ]
    rows.append(["total", "", "", f"{total:,}", "learnable parameters"])
    height = 0.3 * (len(rows) + 1)
    fig, ax = plt.subplots(figsize=(11.5, height + 0.5))
    ax.axis("off")
    table = ax.table(
        cellText=rows,
        colLabels=["layer", "type", "output shape", "parameters", "note"],
        cellLoc="left",
        colLoc="left",
        bbox=[0.0, 0.0, 1.0, 1.0],
        colWidths=[0.22, 0.22, 0.12, 0.11, 0.33],
    )
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    for (r, c), cell in table.get_celld().items():
        cell.PAD = 0.03  # of the cell's width: matplotlib's 0.1 pushes text off wide cells
        cell.set_edgecolor("#cccccc")
        if c == 3:
            cell.get_text().set_horizontalalignment("right")
            cell._loc = "right"
        if r == 0 or r == len(rows):
            cell.set_text_props(weight="bold")
            cell.set_facecolor("#eeeeee")
    a = cfg.agent
    ax.set_title(
        f"Fig. 2: {label(a.name)} network ({a.network}, hidden {a.hidden}, "
        f"{a.n_residual_blocks} residual blocks, encoding {a.encoding}; {source})",
        fontsize=10,
        loc="left",
    )
    return save_figure(fig, path), layers, total
