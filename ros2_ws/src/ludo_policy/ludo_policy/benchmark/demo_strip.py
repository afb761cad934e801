"""Demo strips of the benchmark report: one test episode per method, view by view.

Like the paper's demo figure: what the UAV saw and what it decided at each viewpoint.
An episode row (``EpisodeRecords.to_json``) holds the start cell and the flat actions; the views
the policy saw are rolled out here with ``ludo_msgs_py.actions`` (the one action space). With the
dataset at hand each view is its slice image (``LudoDataset.target(env, id).views[...]``) with the
target box; without it the report shows the same path as text.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ludo_msgs_py.actions import DEFAULT_MAX_RANGE, ActionType, displacement, from_flat

Cell = tuple[int, int, int]
PNG_METADATA = {'Software': None}  # no version string: identical inputs give identical bytes


@dataclass(frozen=True)
class Step:
    """One view of an episode and the decision taken there (None: the episode ended at T_max)."""

    cell: Cell | None  # None: the move left the data region (out of bounds)
    action: str | None  # 'north 2', 'stop', or None after the last view

    @property
    def off_grid(self) -> bool:
        return self.cell is None


def action_text(flat: int, max_range: int = DEFAULT_MAX_RANGE) -> str:
    kind, rng = from_flat(int(flat), max_range)
    return 'stop' if kind is ActionType.STOP else f'{kind.name.lower()} {rng}'


def episode_steps(
    row: dict[str, Any], max_range: int = DEFAULT_MAX_RANGE, grid: Any = None
) -> list[Step]:
    """The views of one episode row in order, each with the decision taken at it.

    A move that left the data region (``out_of_bounds``, or a cell outside ``grid``) ends the
    path with an off-grid step, as the environment ends such an episode.
    """
    cell: Cell | None = tuple(int(c) for c in row['start_cell'])
    steps: list[Step] = []
    actions = [int(a) for a in row.get('actions', [])]
    for n, flat in enumerate(actions):
        steps.append(Step(cell, action_text(flat, max_range)))
        kind, rng = from_flat(flat, max_range)
        if kind is ActionType.STOP:
            return steps
        d = displacement(kind, rng)
        nxt = (cell[0] + d[0], cell[1] + d[1], cell[2] + d[2])
        last = n == len(actions) - 1
        outside = grid is not None and not grid.contains(nxt)
        if outside or (last and row.get('out_of_bounds')):
            steps.append(Step(None, None))
            return steps
        cell = nxt
    steps.append(Step(cell, None))
    return steps


def path_text(row: dict[str, Any], steps: list[Step]) -> str:
    """'(1,1,0) -north 2-> (1,3,0) -stop-> recognised' — the strip without images."""
    parts = []
    for step in steps:
        parts.append(
            'off the data region' if step.off_grid else '(' + ','.join(map(str, step.cell)) + ')'
        )
        if step.action:
            parts.append(f'\u2014{step.action}\u2192')
    if not row.get('actions') or steps[-1].action is None and not steps[-1].off_grid:
        parts.append('[T_max]' if row.get('actions') else '')
    verdict = (
        'out of bounds'
        if row.get('out_of_bounds')
        else ('recognised' if row.get('recognised') else 'not recognised')
    )
    return ' '.join(p for p in parts if p) + f' \u21d2 {verdict}'


class ViewImages:
    """Slice image + annotation of (env ``<r-s-t>/<target id>``, grid cell) from a LUDO root."""

    def __init__(self, root: Path):
        from ludo_sim.dataset import LudoDataset

        self.root = Path(root)
        self.dataset = LudoDataset.open(self.root, progress=False)

    @property
    def grid(self) -> Any:
        return self.dataset.grid

    def annotation(self, env_name: str, cell: Cell) -> Any:
        env, _, target = str(env_name).partition('/')
        try:
            target_env = self.dataset.target(env, int(target))
        except (KeyError, ValueError):
            return None
        if not self.grid.contains(cell):
            return None
        return target_env.views[self.grid.view_index(cell)]

    def occlusion(self, env_name: str, cell: Cell) -> str | None:
        ann = self.annotation(env_name, cell)
        return None if ann is None else ann.occlusion

    def image(self, env_name: str, cell: Cell):
        """(RGB uint8 slice or None when unreadable, annotation or None when missing)."""
        from ludo_sim.images import read_rgb  # torch-free

        ann = self.annotation(env_name, cell)
        if ann is None:
            return None, None
        try:
            return read_rgb(self.dataset.slice_image_path(ann)), ann
        except ValueError:  # unreadable: the strip shows the cell without its image
            return None, ann


def moving_pays(rows: list[dict[str, Any]]) -> int:
    """2: a method that moved recognised the target where one that stopped at once did not;
    1: the methods' outcomes differ; 0: all alike."""

    def stopped_at_once(row: dict[str, Any]) -> bool:
        acts = row.get('actions') or []
        return len(acts) == 1 and from_flat(int(acts[0]))[0] is ActionType.STOP

    moved_won = any(r.get('recognised') and not stopped_at_once(r) for r in rows)
    stayed_lost = any(not r.get('recognised') and stopped_at_once(r) for r in rows)
    if moved_won and stayed_lost:
        return 2
    return int(len({bool(r.get('recognised')) for r in rows}) > 1)


WHY = {
    2: 'where a method that moved recognises the target and one that stopped at once does not',
    1: 'that one method recognises and another does not',
    0: '',
}


def choose_episode(
    rows: dict[str, list[dict[str, Any]]], images: ViewImages | None
) -> tuple[int | None, str]:
    """The one test episode every strip shows, and why it was chosen.

    Evaluation seeds are fixed, so episode k starts at the same (env, view) for every method.
    Candidates are the episodes whose start view is partially occluded (where moving can pay;
    all shared episodes when there are no images, hence no occlusion labels, or none is partial);
    among them the first where moving paid (``moving_pays`` 2), else where outcomes differ (1),
    else the first candidate.
    """
    lists = [r for r in rows.values() if r]
    if not lists:
        return None, 'no method has per-episode test records'
    n = min(len(r) for r in lists)
    same = [
        k
        for k in range(n)
        if len({(r[k].get('env'), tuple(r[k].get('start_cell', ()))) for r in lists}) == 1
    ]
    if not same:
        return 0, 'episode 0 (the methods do not share start views: check the evaluation seeds)'
    where = 'start-view occlusion unknown'
    candidates = same
    if images is not None:
        partial = [
            k
            for k in same
            if images.occlusion(lists[0][k]['env'], tuple(lists[0][k]['start_cell'])) == 'partial'
        ]
        if partial:
            candidates, where = partial, 'start view partially occluded'
        else:
            where = 'no test episode starts partially occluded'
    scores = [moving_pays([r[k] for r in lists]) for k in candidates]
    best = max(scores)
    k = candidates[scores.index(best)]
    why = f'the first test episode {WHY[best]}' if best else 'the first test episode'
    return k, f'episode {k}: {why} ({where})'


def render_strip(
    path: Path, row: dict[str, Any], steps: list[Step], images: ViewImages, title: str
) -> Path | None:
    """One PNG: every view of the episode with its target box and the decision taken there."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    frames = [images.image(row['env'], s.cell) if not s.off_grid else (None, None) for s in steps]
    if not any(img is not None for img, _ in frames):
        return None
    columns = max(len(steps), 3)  # room for the title under a one-view (passive) episode
    fig, axes = plt.subplots(1, columns, figsize=(1.7 * columns + 0.3, 2.35), squeeze=False)
    for ax in axes[0][len(steps) :]:
        ax.axis('off')
    for t, (ax, step, (img, ann)) in enumerate(zip(axes[0], steps, frames)):
        ax.set_xticks([])
        ax.set_yticks([])
        if img is not None:
            ax.imshow(img, interpolation='nearest')
            if ann is not None and ann.occlusion != 'full':
                x0, y0, x1, y1 = ann.bbox
                ax.add_patch(
                    Rectangle(
                        (x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False, lw=1.2, ec='#ffcc00'
                    )
                )
        else:
            ax.set_facecolor('#f2d7d5' if step.off_grid else '#eeeeee')
            ax.text(
                0.5,
                0.5,
                'off the\ndata region' if step.off_grid else 'no image',
                ha='center',
                va='center',
                fontsize=8,
                transform=ax.transAxes,
            )
        cell = 'out' if step.off_grid else ','.join(map(str, step.cell))
        occ = f' {ann.occlusion}' if ann is not None else ''
        ax.set_title(f't={t} ({cell}){occ}', fontsize=7.5)
        if step.action:
            ax.set_xlabel(
                f'\u2192 {step.action}',
                fontsize=8.5,
                color='#1f4e79' if step.action != 'stop' else '#7b241c',
            )
    verdict = (
        'out of bounds'
        if row.get('out_of_bounds')
        else ('recognised' if row.get('recognised') else 'not recognised')
    )
    fig.suptitle(
        f'{title}: {verdict}, return {float(row.get("return", 0.0)):.2f}, '
        f'distance {row.get("distance", 0)}',
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, metadata=PNG_METADATA)
    plt.close(fig)
    return path
