"""Pictures of planned grasps (matplotlib, headless PNG).

- HAF (like the paper's Figs. 3 and 7): the height grid of the best grasp's roll/tilt, its
  grasp classification grid (SVM decision > threshold, shaded by the neighbour weight of
  eq. 6) and a top view of the cloud with the top grasps.
- LoCoMo (like its Fig. 1): the down-sampled cloud coloured by contact probability, top and
  side views, with the top grasps.
- Any planner: the cloud coloured by height (top and side views) with the top grasps.

Grasps are drawn with their finger positions (``finger_points``, the -y finger first): a
line between the two fingertips' contact points, a dot per finger, the rank beside it and
the approach direction as an arrow ending at the TCP. World (cloud) frame, metres; grid
panels in cells of the grid frame G.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from bin_picking.grasp import GraspCandidate

MAX_SCATTER_POINTS = 60000


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _subsample(points: np.ndarray, values: Optional[np.ndarray] = None,
               count: int = MAX_SCATTER_POINTS):
    """Every k-th point so that at most ``count`` are drawn (deterministic)."""
    step = max(1, int(np.ceil(len(points) / count)))
    if values is None:
        return points[::step], None
    return points[::step], values[::step]


def draw_grasps(ax, grasps: Sequence[GraspCandidate], axes=(0, 1), count: int = 5,
                arrow_length: float = 0.04) -> None:
    """Draw the first ``count`` grasps on ``ax`` projected on the world ``axes`` (0 = x,
    1 = y, 2 = z): finger positions, the closing line, rank labels and the approach."""
    a, b = axes
    colours = ['#d62728', '#ff7f0e', '#2ca02c', '#9467bd', '#8c564b', '#e377c2', '#17becf',
               '#bcbd22', '#7f7f7f', '#1f77b4']
    for rank, grasp in enumerate(list(grasps)[:count]):
        colour = colours[rank % len(colours)]
        fingers = np.asarray(grasp.finger_points, dtype=float).reshape(2, 3)
        ax.plot(fingers[:, a], fingers[:, b], '-', color=colour, linewidth=2.0)
        ax.plot(fingers[:, a], fingers[:, b], 'o', color=colour, markersize=6,
                markeredgecolor='k', markeredgewidth=0.6)
        tcp = grasp.position
        start = tcp - arrow_length * grasp.approach
        ax.annotate('', xy=(tcp[a], tcp[b]), xytext=(start[a], start[b]),
                    arrowprops=dict(arrowstyle='->', color=colour, linewidth=1.2))
        ax.text(fingers[1, a], fingers[1, b], f' {rank + 1}', color=colour, fontsize=9,
                fontweight='bold')


def _cloud_panel(ax, points: np.ndarray, values: np.ndarray, grasps, axes, label: str,
                 cmap: str, vmin=None, vmax=None, figure=None):
    shown, colour = _subsample(points, values)
    size = 1.0 if len(shown) > 20000 else 4.0
    scatter = ax.scatter(shown[:, axes[0]], shown[:, axes[1]], c=colour, s=size, cmap=cmap,
                         vmin=vmin, vmax=vmax, linewidths=0)
    draw_grasps(ax, grasps, axes)
    names = 'xyz'
    ax.set_xlabel(f'{names[axes[0]]} [m]')
    ax.set_ylabel(f'{names[axes[1]]} [m]')
    ax.set_aspect('equal', adjustable='datalim')
    if figure is not None:
        figure.colorbar(scatter, ax=ax, label=label, shrink=0.8)
    return scatter


def plot_cloud_grasps(points: np.ndarray, grasps: Sequence[GraspCandidate], path,
                      title: str = '', values: Optional[np.ndarray] = None,
                      value_label: str = 'height z [m]', cmap: str = 'viridis',
                      vmin=None, vmax=None) -> Path:
    """Top (x-y) and side (x-z) views of ``points`` coloured by ``values`` (default: z)
    with the top grasps; written to ``path`` (PNG). Returns the path."""
    plt = _pyplot()
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    values = points[:, 2] if values is None else np.asarray(values, dtype=float)
    figure, (top, side) = plt.subplots(1, 2, figsize=(13, 5.5))
    _cloud_panel(top, points, values, grasps, (0, 1), value_label, cmap, vmin, vmax, figure)
    top.set_title('top view (x-y) with the top grasps')
    _cloud_panel(side, points, values, grasps, (0, 2), value_label, cmap, vmin, vmax)
    side.set_title('side view (x-z)')
    figure.suptitle(title)
    figure.tight_layout()
    return _save(figure, path)


def plot_locomo(points: np.ndarray, probability: np.ndarray,
                grasps: Sequence[GraspCandidate], path, title: str = '') -> Path:
    """LoCoMo's Fig. 1: the down-sampled cloud coloured by contact probability (0..1), top
    and side views, with the top grasps and their finger positions."""
    return plot_cloud_grasps(points, grasps, path, title or 'LoCoMo contact probability',
                             values=probability, value_label='contact probability',
                             cmap='jet', vmin=0.0, vmax=max(1e-6, float(np.max(probability))
                                                            if len(probability) else 1.0))


def plot_haf(grids, grasps: Sequence[GraspCandidate], points: np.ndarray, path,
             title: str = '', threshold: float = 0.0) -> Path:
    """HAF's Figs. 3 and 7: the height grid of the roll/tilt of the best grasp, its grasp
    classification grid and a top view of the cloud with the top grasps.

    ``grids``: the HAF core's roll/tilt grids (``PlanResult.extras['grids']``: heights,
    evaluated vertices, decisions and weights). Grasps of that grid are marked at their
    vertices.
    """
    plt = _pyplot()
    grids = list(grids)
    figure, axes = plt.subplots(1, 3, figsize=(17, 5.5))
    if grids:
        index = int(grasps[0].details.get('grid_index', 0)) if grasps else 0
        index = min(max(index, 0), len(grids) - 1)
        grid = grids[index]
        heights = np.asarray(grid.grid.heights, dtype=float)
        image = axes[0].imshow(heights.T, origin='lower', cmap='viridis',
                               interpolation='nearest')
        figure.colorbar(image, ax=axes[0], label='height above support [m]', shrink=0.8)
        axes[0].set_title(f'height grid (roll {np.degrees(grid.roll):.0f} deg, tilt '
                          f'{np.degrees(grid.tilt):.0f} deg, {grid.grid.cell_size * 1000:.1f}'
                          ' mm cells)')
        shape = (heights.shape[0] + 1, heights.shape[1] + 1)
        gcg = np.full(shape, np.nan)
        decision = np.asarray(grid.decision, dtype=float)
        weight = np.asarray(grid.weight, dtype=float)
        positive = decision > threshold
        gcg[grid.vertex_i, grid.vertex_j] = 0.0
        gcg[grid.vertex_i[positive], grid.vertex_j[positive]] = np.maximum(
            weight[positive], 1e-3)
        image = axes[1].imshow(gcg.T, origin='lower', cmap='magma', interpolation='nearest')
        figure.colorbar(image, ax=axes[1], label='neighbour weight of positive vertices '
                                                 '(0 = classified as no grasp)', shrink=0.8)
        axes[1].set_title(f'grasp classification grid: {int(positive.sum())} of '
                          f'{len(decision)} vertices positive')
        for rank, grasp in enumerate(list(grasps)[:10]):
            if int(grasp.details.get('grid_index', -1)) != index:
                continue
            vi, vj = grasp.details.get('vertex', (None, None))
            if vi is None:
                continue
            # a vertex is the corner between cells i-1 and i: -0.5 in the height image
            for ax, offset in ((axes[0], -0.5), (axes[1], 0.0)):
                ax.plot(vi + offset, vj + offset, 's', markersize=9, markerfacecolor='none',
                        markeredgecolor='red', markeredgewidth=1.5)
                ax.text(vi + offset, vj + offset, f' {rank + 1}', color='red', fontsize=9,
                        fontweight='bold')
        for ax in axes[:2]:
            ax.set_xlabel('grid x (cells)')
            ax.set_ylabel('grid y = closing direction (cells)')
    else:
        for ax in axes[:2]:
            ax.text(0.5, 0.5, 'no roll/tilt grid was built', ha='center', transform=ax.transAxes)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    _cloud_panel(axes[2], points, points[:, 2], grasps, (0, 1), 'height z [m]', 'viridis',
                 figure=figure)
    axes[2].set_title('cloud (top view) with the top grasps')
    figure.suptitle(title or 'HAF grasp planning')
    figure.tight_layout()
    return _save(figure, path)


def _save(figure, path) -> Path:
    import matplotlib.pyplot as plt
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path
