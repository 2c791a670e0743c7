"""Draw the pictures of the "Construction sites" page: each shipped layout at the start of
an episode, with its spawn and goal regions shaded.

Run from the repository root after changing a layout (the build does not run it):

    python docs/site_pictures.py            # writes docs/assets/layout_<name>.png
    python docs/site_pictures.py OUT_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from casn_marl.layouts import available_layouts, load_layout
from casn_marl.render import draw_frame, snapshot
from casn_marl.world import CrowdWorld

#: The episode each picture shows, and how many workers it places.
SEED, WORKERS = 3, 10


def picture(name: str, path: Path, size_in: float = 5.0) -> Path:
    """Write ``path``: layout ``name`` at the reset of episode :data:`SEED`."""
    world = CrowdWorld(None, 1, human_policy="static", n_humans=WORKERS, layout=name)
    world.reset(SEED)
    figure = Figure(figsize=(size_in * 1.3, size_in), dpi=100)
    FigureCanvasAgg(figure)
    ax = figure.add_axes((0.06, 0.06, 0.7, 0.88))
    draw_frame(ax, snapshot(world), regions=True)
    # The legend beside the site rather than over it.
    handles = ax.get_legend().legend_handles + [
        Patch(facecolor="0.93", edgecolor="0.5", linestyle=":", label="spawn / goal region"),
        Line2D([], [], marker="x", color="0.3", linestyle="none", label="waypoint"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7)
    ax.set_title(f"{name}: {load_layout(name).description}", fontsize=8)
    figure.savefig(path)
    return path


def main(out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    return [picture(name, out / f"layout_{name}.png") for name in available_layouts()]


if __name__ == "__main__":
    root = Path(__file__).resolve().parent
    for written in main(Path(sys.argv[1]) if len(sys.argv) > 1 else root / "assets"):
        print(f"wrote {written}")
