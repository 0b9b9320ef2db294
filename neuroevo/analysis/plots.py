"""Figures as ``matplotlib.figure.Figure`` objects (no pyplot state), saved as PNG and sent
to TensorBoard by the run."""
from matplotlib.figure import Figure


def panels(x, rows, *, xlabel, title=None):
    """One axis per entry of ``rows``: ``(ylabel, [(label, values, style), ...])``, sharing ``x``."""
    fig = Figure(figsize=(7, 2.2 * len(rows)), layout="constrained")
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (ylabel, lines) in zip(axes, rows):
        for label, values, style in lines:
            ax.plot(x, values, style, label=label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(lines) > 1:
            ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel(xlabel)
    if title:
        fig.suptitle(title)
    return fig


def fitness_curve(history):
    """Best and mean raw fitness against generation, with the mutation probability below."""
    generations = [h["generation"] for h in history]
    return panels(generations, [
        ("fitness", [("best", [h["best"] for h in history], "-"),
                     ("mean", [h["mean"] for h in history], "-")]),
        ("pm", [("pm", [h["pm"] for h in history], "-")]),
    ], xlabel="generation")
