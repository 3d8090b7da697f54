"""PNG figures like the paper's Figs. 5 to 7, drawn headless with matplotlib's Agg backend.

- ``flexion_<type>.png``: every subject's flexion curve per joint over 0-100 % of the trial
  (Figs. 5 and 6, one thin line a subject);
- ``peak_flexion.png``: mean peak flexion with SD per joint and trial type (Fig. 7);
- ``bands_<type>.png``: mean +- SD of every component per joint.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.stats import Population, percent_axis
from ..config import COMPONENTS
from ..formats.xlsx import atomic_path
from ..numerics.gait import joint_side


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _grid(n: int) -> tuple[int, int]:
    cols = 3 if n % 3 == 0 or n > 4 else n
    return int(np.ceil(n / cols)), cols


def _save(plt, fig, path: Path) -> Path:
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def _margins(fig, *, left: float = 0.75, right: float = 0.2, bottom: float = 0.55,
             top: float = 0.65, wgap: float = 0.75, hgap: float = 0.65) -> None:
    """Fixed margins and gaps, in inches (room for the tick labels, an axis label, the axes'
    titles and the figure's title): what constrained layout found, without its cost (it
    took 40 % of drawing a batch's plots, each figure laid out by a solver)."""
    width, height = fig.get_size_inches()
    rows, cols = fig.axes[0].get_gridspec().get_geometry() if fig.axes else (1, 1)
    axes_w = (width - left - right - wgap * (cols - 1)) / cols
    axes_h = (height - bottom - top - hgap * (rows - 1)) / rows
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height,
                        top=1 - top / height, wspace=wgap / axes_w, hspace=hgap / axes_h)


def _joint_grid(plt, n_joints: int):
    """A figure with one axes per joint, the spare axes hidden."""
    rows, cols = _grid(n_joints)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False,
                             sharex=True)
    _margins(fig)
    for ax in list(axes.flat)[n_joints:]:
        ax.set_visible(False)
    for ax in list(axes.flat)[:n_joints]:
        ax.set_xlabel("% of trial")
        ax.set_ylabel("degrees")
    return fig, list(axes.flat)


def _bands(ax, x: np.ndarray, mean: np.ndarray, sd: np.ndarray) -> None:
    """Mean +- SD of each component ``(101, 3)`` of one joint."""
    for c, comp in enumerate(COMPONENTS):
        ax.plot(x, mean[:, c], label=comp)
        ax.fill_between(x, mean[:, c] - sd[:, c], mean[:, c] + sd[:, c], alpha=0.25)


def plot_population(pop: Population, out_dir: str | Path) -> list[Path]:
    """Draw every figure of a population into ``out_dir``; returns the files written."""
    plt = _pyplot()
    from matplotlib.collections import LineCollection

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    x = percent_axis()
    nj = len(pop.joints)
    for t in pop.trial_types:
        curves = pop.subject_curves[t]
        fig, axes = _joint_grid(plt, nj)
        for j, joint in enumerate(pop.joints):
            ax = axes[j]
            segs = [np.column_stack([x, c[:, j, 0]]) for c in curves.values()]
            ax.add_collection(LineCollection(segs, linewidths=0.8, alpha=0.6))
            ax.plot(x, pop.curves_mean[t][:, j, 0], color="k", lw=2, label="mean")
            ax.autoscale()
            ax.set_title(f"{joint} flexion")
        fig.suptitle(f"{t}: flexion/extension of {len(curves)} subject(s)")
        written.append(_save(plt, fig, out / f"flexion_{t}.png"))

        fig, axes = _joint_grid(plt, nj)
        for j, joint in enumerate(pop.joints):
            _bands(axes[j], x, pop.curves_mean[t][:, j], pop.curves_sd[t][:, j])
            axes[j].set_title(joint)
        axes[0].legend(fontsize="small")
        fig.suptitle(f"{t}: mean +- SD over {len(curves)} subject(s)")
        written.append(_save(plt, fig, out / f"bands_{t}.png"))

    for t in sorted(pop.cycles_mean):          # gait trials over the gait cycle (docs/gait.md)
        fig, axes = _joint_grid(plt, nj)
        n_subjects = int(np.nanmax(pop.cycles_n[t])) if pop.cycles_n[t].size else 0
        for j, joint in enumerate(pop.joints):
            _bands(axes[j], x, pop.cycles_mean[t][:, j], pop.cycles_sd[t][:, j])
            side = joint_side(joint)
            offs = pop.foot_off_pct.get(t, {})
            off = offs.get(side) if side else (np.mean(list(offs.values())) if offs else None)
            if off is not None and np.isfinite(off):
                axes[j].axvline(off, color="0.4", ls="--", lw=1, label="foot off")
            axes[j].set_title(joint)
            axes[j].set_xlabel("% of gait cycle")
        axes[0].legend(fontsize="small")
        fig.suptitle(f"{t}: mean +- SD over the gait cycle, {n_subjects} subject(s)")
        written.append(_save(plt, fig, out / f"cycles_{t}.png"))

    for t in sorted(pop.kinetics_mean):        # moments and powers over the cycle (docs/kinetics.md)
        joints = pop.kinetic_joints
        mean, sd = pop.kinetics_mean[t], pop.kinetics_sd[t]
        n_subjects = int(np.nanmax(pop.kinetics_n[t])) if pop.kinetics_n[t].size else 0
        fig, axes = plt.subplots(2, len(joints), figsize=(2.6 * len(joints), 5.2), squeeze=False)
        _margins(fig, left=0.85, wgap=0.45)
        for j, joint in enumerate(joints):
            for row, (q, label) in enumerate(((0, "flexion moment (N m/kg)"),
                                              (3, "power (W/kg)"))):
                ax = axes[row, j]
                m, s_ = mean[:, j, q], sd[:, j, q]
                ax.fill_between(x, m - s_, m + s_, alpha=0.3, lw=0)
                ax.plot(x, m, lw=1.5)
                ax.axhline(0.0, color="0.6", lw=0.6)
                ax.set_title(f"{joint}" if row == 0 else "", fontsize="small")
                ax.set_ylabel(label if j == 0 else "", fontsize="small")
                ax.set_xlabel("% of gait cycle" if row == 1 else "", fontsize="small")
        fig.suptitle(f"{t}: moments and powers on the plates' cycles, mean +- SD, "
                     f"{n_subjects} subject(s)")
        written.append(_save(plt, fig, out / f"kinetics_{t}.png"))

    if pop.trial_types:
        fig, ax = plt.subplots(figsize=(min(14, max(6, 2 + 0.45 * nj * len(pop.trial_types))), 4.5))
        _margins(fig, top=0.45)
        width = 0.8 / len(pop.trial_types)
        idx = np.arange(nj)
        by_type: dict[str, dict[str, tuple]] = {}
        for t, joint, mean, sd, n in pop.peak_flexion:
            by_type.setdefault(t, {})[joint] = (mean, sd, n)
        for k, t in enumerate(pop.trial_types):
            vals = [by_type[t].get(joint, (np.nan, np.nan, 0)) for joint in pop.joints]
            means = [v[0] for v in vals]
            sds = [0.0 if not np.isfinite(v[1]) else v[1] for v in vals]
            ax.bar(idx + k * width, means, width, yerr=sds, capsize=3,
                   label=f"{t} (n={max(v[2] for v in vals)})")
        ax.set_xticks(idx + width * (len(pop.trial_types) - 1) / 2, pop.joints)
        ax.set_ylabel("peak flexion (degrees)")
        ax.set_title("Peak flexion, mean and SD across subjects")
        ax.legend(fontsize="small")
        written.append(_save(plt, fig, out / "peak_flexion.png"))
    return written
