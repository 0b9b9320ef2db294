"""Figures as ``matplotlib.figure.Figure`` objects (no pyplot state), saved as PNG and sent
to TensorBoard by the run."""
import numpy as np

# matplotlib is imported where a figure is drawn: importing it costs 0.5 s, which every process
# importing the tasks would pay (a refused recipe, a torchrun rank, a run with figures off)


def panels(x, rows, *, xlabel, title=None):
    """One axis per entry of ``rows``: ``(ylabel, [(label, values, style), ...])``, sharing ``x``."""
    from matplotlib.figure import Figure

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


def pixels(figure, dpi=100):
    """The figure drawn once by Agg at ``dpi``: its RGBA pixels, an (H, W, 4) uint8 array. A run
    writes these to its PNG file and to TensorBoard; ``savefig`` and TensorBoard's
    ``add_figure`` would each draw the figure again (with the constrained layout, most of a
    run's closing second)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figure.set_dpi(dpi)
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    return np.array(canvas.buffer_rgba())


def fitness_curve(history):
    """Best and mean raw fitness against generation, with the mutation probability below."""
    generations = [h["generation"] for h in history]
    return panels(generations, [
        ("fitness", [("best", [h["best"] for h in history], "-"),
                     ("mean", [h["mean"] for h in history], "-")]),
        ("pm", [("pm", [h["pm"] for h in history], "-")]),
    ], xlabel="generation")
