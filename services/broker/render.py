"""Draw a task as Fig. 3.1 and 3.24 do: nodes in layers from the start, edges labelled with events.

Shapes: a primitive is a rounded box, a perceptual primitive an ellipse, a sub-task a double box, an
outcome a circle (filled).  Layers are the breadth-first depth from the start node; edges back to an
earlier layer (the cycles) bend around the side.  Drawn with matplotlib (Agg): SVG or PNG by the
output's suffix.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Ellipse, FancyArrowPatch, FancyBboxPatch, Rectangle  # noqa: E402

from common.tasks import Task  # noqa: E402

NODE_W, NODE_H = 2.2, 0.7  # node size, drawing units
LAYER_DY, COLUMN_DX = 1.6, 2.8  # spacing between layers and between nodes of a layer
COLOURS = {"primitive": "#dbe9f6", "perceptual": "#e3f2d9", "task": "#fbe7c6", "outcome": "#d9d9d9"}


def layout(task: Task) -> dict[str, tuple[float, float]]:
    """Node and outcome id -> (x, y) centre: breadth-first layers from the start; the first outcome
    under the last layer, the others in a column to the right (the failure exits of every layer)."""
    succ = {n.id: list(n.on.values()) for n in task.nodes}
    depth = {task.start: 0}
    order = [task.start]
    for nid in order:
        for t in succ.get(nid, []):
            if t not in depth and t not in task.outcomes:
                depth[t] = depth[nid] + 1
                order.append(t)
    last = max(depth.values(), default=0)
    for n in task.nodes:  # unreachable nodes: a layer of their own, after the rest
        if n.id not in depth:
            depth[n.id] = last + 1
    layers: dict[int, list[str]] = {}
    for n in task.nodes:
        layers.setdefault(depth[n.id], []).append(n.id)
    pos = {}
    for d, members in layers.items():
        for i, nid in enumerate(members):
            pos[nid] = ((i - (len(members) - 1) / 2) * COLUMN_DX, -d * LAYER_DY)
    bottom = -(max(layers) + 1) * LAYER_DY
    right = max(x for x, _ in pos.values()) + COLUMN_DX * 1.2
    first, *others = task.outcomes
    pos[first] = (0.0, bottom)
    for i, o in enumerate(others):
        pos[o] = (right, bottom / 2 - i * LAYER_DY)
    return pos


def _kind(task: Task, nid: str, perceptual: Mapping[str, bool]) -> str:
    if nid in task.outcomes:
        return "outcome"
    node = task.node(nid)
    if node.task:
        return "task"
    return "perceptual" if perceptual.get(node.primitive or "", False) else "primitive"


def _draw_node(ax, kind: str, x: float, y: float, label: str) -> None:
    fc = COLOURS[kind]
    if kind == "outcome":
        ax.add_patch(Circle((x, y), 0.42, fc=fc, ec="black", lw=1.2))
    elif kind == "perceptual":
        ax.add_patch(Ellipse((x, y), NODE_W, NODE_H * 1.2, fc=fc, ec="black", lw=1.2))
    elif kind == "task":
        ax.add_patch(Rectangle((x - NODE_W / 2, y - NODE_H / 2), NODE_W, NODE_H, fc=fc, ec="black", lw=1.2))
        ax.add_patch(
            Rectangle(
                (x - NODE_W / 2 + 0.08, y - NODE_H / 2 + 0.08),
                NODE_W - 0.16,
                NODE_H - 0.16,
                fc="none",
                ec="black",
                lw=0.8,
            )
        )
    else:
        ax.add_patch(
            FancyBboxPatch(
                (x - NODE_W / 2, y - NODE_H / 2),
                NODE_W,
                NODE_H,
                boxstyle="round,pad=0.02,rounding_size=0.2",
                fc=fc,
                ec="black",
                lw=1.2,
            )
        )
    ax.text(x, y, label, ha="center", va="center", fontsize=8)


def render(task: Task, out: str | Path, perceptual: Mapping[str, bool] | None = None) -> Path:
    """Draw ``task`` to ``out`` (``.svg`` or ``.png``); ``perceptual``: primitive name -> is perceptual."""
    out = Path(out)
    if out.suffix.lower() not in (".svg", ".png"):
        raise ValueError(f"{out}: the output must end in .svg or .png")
    perceptual = perceptual or {}
    pos = layout(task)
    xs, ys = [p[0] for p in pos.values()], [p[1] for p in pos.values()]
    fig, ax = plt.subplots(
        figsize=(max(4.0, (max(xs) - min(xs)) / 1.6 + 3), max(3.0, (max(ys) - min(ys)) / 1.6 + 2))
    )
    for nid, (x, y) in pos.items():
        if nid in task.outcomes:
            label = nid
        else:
            node = task.node(nid)
            label = f"{nid}\n({node.primitive or 'task ' + (node.task or '')})"
        _draw_node(ax, _kind(task, nid, perceptual), x, y, label)
    _draw_edges(ax, task, pos)
    ax.set_title(
        f"task {task.name}" + (f": {task.description}" if task.description else ""), fontsize=9, wrap=True
    )
    ax.set_xlim(min(xs) - NODE_W - 1.0, max(xs) + NODE_W + 1.0)
    ax.set_ylim(min(ys) - 1.0, max(ys) + 1.0)
    ax.set_aspect("equal")
    ax.axis("off")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return out


def _anchor(pos, nid: str, toward: tuple[float, float], is_outcome: bool) -> tuple[float, float]:
    """The point of ``nid``'s outline facing ``toward`` (a box's side or top/bottom, a circle's rim)."""
    x, y = pos[nid]
    dx, dy = toward[0] - x, toward[1] - y
    if is_outcome:
        n = max((dx * dx + dy * dy) ** 0.5, 1e-9)
        return x + 0.42 * dx / n, y + 0.42 * dy / n
    if abs(dx) * NODE_H > abs(dy) * NODE_W:  # leaves through a side
        return x + (NODE_W / 2 if dx > 0 else -NODE_W / 2), y
    return x, y + (NODE_H / 2 if dy > 0 else -NODE_H / 2)


def _blocked(pos: Mapping[str, tuple[float, float]], src: str, dst: str) -> bool:
    """Whether the straight segment from ``src`` down to ``dst`` passes through another node's box."""
    (x0, y0), (x1, y1) = pos[src], pos[dst]
    if y1 >= y0:
        return False
    for nid, (x, y) in pos.items():
        if nid in (src, dst) or not (y1 < y < y0):
            continue
        xl = x0 + (x1 - x0) * (y - y0) / (y1 - y0)  # the segment's x at that node's height
        if abs(xl - x) < NODE_W / 2:
            return True
    return False


def _draw_edges(ax, task: Task, pos: Mapping[str, tuple[float, float]]) -> None:
    grouped: dict[tuple[str, str], list[str]] = {}
    for n in task.nodes:
        for event, target in n.on.items():
            if target in pos:
                grouped.setdefault((n.id, target), []).append(event)
    for (src, dst), events in grouped.items():
        (x0, y0), (x1, y1) = pos[src], pos[dst]
        if src == dst:  # a loop on itself
            a, b = (x0 + NODE_W / 2, y0 + 0.15), (x0 + NODE_W / 2, y0 - 0.15)
            style, label_at = "arc3,rad=-1.8", (x0 + NODE_W / 2 + 0.7, y0)
        elif _blocked(pos, src, dst):  # a straight line would cross a node: bend around the right side
            a, b = (x0 + NODE_W / 2, y0), (x1 + NODE_W / 2 if dst not in task.outcomes else x1 + 0.42, y1)
            style = "arc3,rad=-0.5"
            label_at = (max(a[0], b[0]) + 0.7, (a[1] + b[1]) / 2)
        else:
            back = y1 >= y0 and dst not in task.outcomes  # a cycle: bend around the left side
            a = (x0 - NODE_W / 2, y0) if back else _anchor(pos, src, (x1, y1), False)
            b = (x1 - NODE_W / 2, y1) if back else _anchor(pos, dst, (x0, y0), dst in task.outcomes)
            style = "arc3,rad=-0.5" if back else "arc3,rad=0.0"
            t = 0.35  # labels near the source: edges into one outcome converge at its end
            label_at = (a[0] + t * (b[0] - a[0]) - (0.6 if back else 0.0), a[1] + t * (b[1] - a[1]))
        ax.add_patch(
            FancyArrowPatch(
                a, b, connectionstyle=style, arrowstyle="-|>", mutation_scale=10, lw=0.9, color="#333333"
            )
        )
        ax.text(
            *label_at,
            ", ".join(events),
            fontsize=7,
            ha="center",
            va="center",
            color="#333366",
            bbox={"fc": "white", "ec": "none", "pad": 0.5},
        )


def perceptual_names(vocabularies: list[list[dict[str, Any]]]) -> dict[str, bool]:
    """Primitive name -> perceptual, from vocabulary documents."""
    return {e["name"]: bool(e.get("perceptual")) for doc in vocabularies for e in doc}
