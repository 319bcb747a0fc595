"""Exports of a thresholded CRWM graph: edges CSV, GraphML, DOT, Mermaid and a PNG drawing."""

from __future__ import annotations

import io
from collections.abc import Iterable
from pathlib import Path
from xml.sax.saxutils import escape

from crwm.errors import InputError
from crwm.graph import CausalGraph, Edge

FORMATS = ("csv", "graphml", "dot", "mermaid", "png")


def _edges(graph: CausalGraph, nodes: Iterable[str] | None) -> tuple[list[str], list[Edge]]:
    names = list(nodes) if nodes is not None else list(graph.artifact.variables)
    return names, graph.edges(names)


def to_csv(graph: CausalGraph, nodes: Iterable[str] | None = None) -> str:
    _, edges = _edges(graph, nodes)
    lines = ["source,target,weight,sign"] + [f"{e.source},{e.target},{e.weight:.6f},{e.sign}" for e in edges]
    return "\n".join(lines) + "\n"


def to_mermaid(graph: CausalGraph, nodes: Iterable[str] | None = None) -> str:
    names, edges = _edges(graph, nodes)
    used = {e.source for e in edges} | {e.target for e in edges} | {graph.score}
    lines = ["flowchart LR"]
    for v in names:
        if v in used:
            lines.append(f"    {v}(({v}))" if v == graph.score else f"    {v}[{v}]")
    for e in edges:
        lines.append(f"    {e.source} -->|{'+' if e.sign > 0 else '-'}{e.weight:.2f}| {e.target}")
    lines.append(f"    style {graph.score} fill:#d62728,color:#fff")
    return "\n".join(lines) + "\n"


def to_dot(graph: CausalGraph, nodes: Iterable[str] | None = None) -> str:
    names, edges = _edges(graph, nodes)
    lines = ["digraph crwm {", "  rankdir=LR;"]
    for v in names:
        style = ' style=filled fillcolor="#d62728" fontcolor=white' if v == graph.score else ""
        lines.append(f'  "{v}" [shape={"doublecircle" if v == graph.score else "box"}{style}];')
    for e in edges:
        color = "#1f77b4" if e.sign > 0 else "#ff7f0e"
        lines.append(
            f'  "{e.source}" -> "{e.target}" [weight={e.weight:.4f} penwidth={0.5 + 3 * e.weight:.2f} '
            f'color="{color}" label="{e.sign * e.weight:+.2f}"];'
        )
    lines.append("}")
    return "\n".join(lines) + "\n"


def to_graphml(graph: CausalGraph, nodes: Iterable[str] | None = None) -> str:
    names, edges = _edges(graph, nodes)
    out = io.StringIO()
    out.write('<?xml version="1.0" encoding="UTF-8"?>\n')
    out.write('<graphml xmlns="http://graphml.graphdrawing.org/xmlns">\n')
    out.write('  <key id="weight" for="edge" attr.name="weight" attr.type="double"/>\n')
    out.write('  <key id="sign" for="edge" attr.name="sign" attr.type="int"/>\n')
    out.write('  <key id="is_score" for="node" attr.name="is_score" attr.type="boolean"/>\n')
    out.write('  <graph id="crwm" edgedefault="directed">\n')
    for v in names:
        out.write(f'    <node id="{escape(v)}"><data key="is_score">{str(v == graph.score).lower()}</data></node>\n')
    for e in edges:
        out.write(
            f'    <edge source="{escape(e.source)}" target="{escape(e.target)}">'
            f'<data key="weight">{e.weight:.6f}</data><data key="sign">{e.sign}</data></edge>\n'
        )
    out.write("  </graph>\n</graphml>\n")
    return out.getvalue()


def draw_png(graph: CausalGraph, path: str | Path, nodes: Iterable[str] | None = None, title: str = "") -> Path:
    """Draw the graph: score node in red, edge width by weight, blue positive / orange negative edges."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import networkx as nx

    names, edges = _edges(graph, nodes)
    g = nx.DiGraph()
    g.add_nodes_from(names)
    for e in edges:
        g.add_edge(e.source, e.target, weight=e.weight, sign=e.sign)
    # Layered drawing: score on the right, each node one column left of its nearest path to score,
    # spurious nodes in the leftmost column.
    hops = nx.single_source_shortest_path_length(g.reverse(copy=False), graph.score) if graph.score in g else {}
    far = max(hops.values(), default=0) + 1
    for v in g.nodes:
        g.nodes[v]["layer"] = far - hops.get(v, far)
    pos = nx.multipartite_layout(g, subset_key="layer", align="vertical", scale=1.0)
    fig, ax = plt.subplots(figsize=(4 + 3 * far, 2 + 0.9 * max(1, len(names)) ** 0.8), dpi=100)
    colors = ["#d62728" if v == graph.score else ("#9ecae1" if graph.is_valid(v) else "#dddddd") for v in g.nodes]
    sizes = [1800 if v == graph.score else 900 for v in g.nodes]
    nx.draw_networkx_nodes(g, pos, node_color=colors, node_size=sizes, ax=ax)
    nx.draw_networkx_labels(g, pos, font_size=8, ax=ax)
    nx.draw_networkx_edges(
        g,
        pos,
        width=[0.5 + 4 * d["weight"] for _, _, d in g.edges(data=True)],
        edge_color=["#1f77b4" if d["sign"] > 0 else "#ff7f0e" for _, _, d in g.edges(data=True)],
        arrows=True,
        arrowsize=14,
        node_size=sizes,
        connectionstyle="arc3,rad=0.08",
        ax=ax,
    )
    ax.set_title(
        (title or f"CRWM graph (tau = {graph.tau:.3g})")
        + "\nnodes: blue valid, grey spurious, red score; edges: blue +, orange -, width = weight"
    )
    ax.axis("off")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def export(graph: CausalGraph, fmt: str, path: str | Path, nodes: Iterable[str] | None = None) -> Path:
    """Write the graph in one of FORMATS to `path`."""
    if fmt not in FORMATS:
        raise InputError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}.")
    if fmt == "png":
        return draw_png(graph, path, nodes)
    text = {"csv": to_csv, "graphml": to_graphml, "dot": to_dot, "mermaid": to_mermaid}[fmt](graph, nodes)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p
