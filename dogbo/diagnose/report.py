"""Pictures and the Markdown report of a diagnosis."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dogbo.diagnose.residual import OneStep, rollout_windows  # noqa: E402


def _heatmap(ax, excess: np.ndarray, dofs: list[str], phases: list[str], title: str, vmax: float) -> None:
    im = ax.imshow(np.log10(1.0 + np.clip(excess, 0, None)), aspect="auto", cmap="magma", vmin=0, vmax=vmax)
    ax.set_xticks(range(len(dofs)), dofs, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(phases) + 1), phases + ["all"], fontsize=7)
    ax.set_title(title, fontsize=9)
    return im


def survivors_line(refit: dict | None) -> str:
    """The report's sentence on the survivors' refit (``selection.survivors_refit``): the kept
    terms' values before and after, or why it was skipped; empty if it did not run."""
    if not refit:
        return ""
    if "skipped" in refit:
        return f"The refit of the terms the held-out data need was skipped: {refit['skipped']}."
    return (
        "Refit without the terms the held-out data did not need (value before and after): "
        + ", ".join(f"{k} {a:.4g} -> {b:.4g}" for k, (a, b) in refit.items())
        + "."
    )


def write_report(out: Path, diagnosis: dict, extras: dict) -> None:
    """``out/residuals.png``, ``out/overlay.png`` and ``out/report.md``."""
    dofs, phases = extras["dof_names"], extras["phases"]
    before, after = extras["excess_before"], extras["excess_after"]
    vmax = max(float(np.log10(1.0 + np.clip(before, 0, None).max())), 0.5)
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.45 * len(phases) + 3), sharey=True)
    _heatmap(axes[0], before, dofs, phases, "nominal model: excess residual power over the floor", vmax)
    im = _heatmap(axes[1], after, dofs, phases, "corrected model", vmax)
    fig.colorbar(im, ax=axes, label="log10(1 + excess)")
    fig.savefig(out / "residuals.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    # overlay: open-loop windows on the first held-out recording, at the most affected DoF
    held = extras["heldout"][:1]
    engine = OneStep(extras["nominal"], held)
    try:
        col = int(np.argmax(before[-1])) if before.size else 0
        nominal = extras["nominal"]
        jnt = [j for j in range(nominal.njnt) if nominal.jnt_dofadr[j] == col]
        qcol = int(nominal.jnt_qposadr[jnt[0]]) if jnt else col
        horizon = max(0.1, min(0.3, 0.1 * held[0].duration_s))
        _, start, qn, rec = rollout_windows(engine, nominal, None, horizon, every_s=horizon)
        _, _, qa, _ = rollout_windows(engine, extras["after"], extras["timing"], horizon, every_s=horizon)
        dt = held[0].dt
        fig, ax = plt.subplots(figsize=(10, 3.2))
        shown = start * dt < 3.0
        ax.plot(
            held[0].time[held[0].time < 3.0 + horizon],
            held[0].qpos[held[0].time < 3.0 + horizon, qcol],
            color="black",
            lw=1.2,
            label="recorded",
        )
        for i in np.flatnonzero(shown):
            t = (start[i] + 1 + np.arange(qn.shape[1])) * dt
            ax.plot(t, qn[i, :, qcol], color="tab:red", lw=1, label="nominal model" if i == 0 else None)
            ax.plot(t, qa[i, :, qcol], color="tab:green", lw=1, ls="--", label="corrected model" if i == 0 else None)
        ax.set_xlabel("time, s")
        ax.set_ylabel(f"qpos of {dofs[col]}")
        ax.set_title(f"held-out {held[0].name}: {horizon:.2g} s open-loop windows on the recorded commands", fontsize=9)
        ax.legend(fontsize=8)
        fig.savefig(out / "overlay.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    finally:
        engine.close()

    f = diagnosis["fit"]
    lines = [f"# Diagnosis of {Path(diagnosis['model']['path']).name}", "", f"**Verdict: {diagnosis['verdict']}**", ""]
    if diagnosis["model"]["note"]:
        lines += [f"Note: {diagnosis['model']['note']}.", ""]
    nz = diagnosis["noise"]
    lines += [
        f"Sensor noise ({'estimated' if nz['estimated'] else 'given'}): qpos {nz['qpos']:.3g}, "
        f"qvel {nz['qvel']:.3g} (estimate from the data: {nz['estimate']['qpos']:.3g}, "
        f"{nz['estimate']['qvel']:.3g}"
        + (f" ± {50 * se:.1f} %" if (se := nz["estimate"].get("qvel_power_se")) is not None else "")
        + ").",
        "",
        "## Named effects",
        "",
    ]
    if diagnosis["effects"]:
        lines += [
            "| kind | target | nominal | fitted | 95 % interval | unit | confidence |",
            "|---|---|---|---|---|---|---|",
        ]
        for e in diagnosis["effects"]:
            lines.append(
                f"| {e.get('physics', e['kind'])} | {e['target']} | {e['nominal']:.4g} | {e['value']:.4g} | "
                f"[{e['interval'][0]:.4g}, {e['interval'][1]:.4g}] | {e['unit']} | {e['confidence']:.2f} |"
            )
    else:
        lines.append("None.")
    bud = diagnosis.get("budget") or {}
    if bud.get("hit"):
        lines += [
            "",
            "## Search budget",
            "",
            f"The search stopped at the budget of {bud['budget_s']:g} s (the stages after it were reserved "
            f"{bud['reserve_s']:.1f} s) and skipped:",
            "",
            *[f"- {what}" for what in bud["skipped"]],
            "",
            "What it skipped could have named more, or other, effects: rerun with a larger budget to be sure.",
        ]
    if diagnosis.get("weak_terms"):
        worst = diagnosis["selection"].get("worst_dof")
        lines += [
            "",
            "Accepted on the training recordings, not named (refuted on the held-out windows or weak): "
            + ", ".join(f"{t['kind']}:{t['target']}" for t in diagnosis["weak_terms"])
            + "."
            + (
                f" The largest excess over the floor is {100 * worst['excess']:.1f} % at {worst['dof']}, "
                f"{worst['excess'] / worst['sd']:.1f} standard errors above the floor (its replicates' "
                "spread and the error of its level together)."
                if worst and worst.get("sd")
                else ""
            ),
        ]
    refit_line = survivors_line(diagnosis["selection"].get("survivors_refit"))
    if refit_line:
        lines += ["", refit_line]
    lines += ["", "## Located and unexplained", ""]
    sig = [c for c in diagnosis["located"] if c["significant"]]
    lines.append(
        "Located before the fit (DoF, phase, excess over the floor): "
        + (", ".join(f"{c['dof']}/{c['phase']} {c['excess']:.2f}" for c in sig[:12]) or "nothing")
        + "."
    )
    lines.append("")
    lines.append(
        "Left above the floor after the fit: "
        + (", ".join(f"{c['dof']}/{c['phase']} {c['excess']:.2f}" for c in diagnosis["unexplained"][:12]) or "nothing")
        + "."
    )
    one, roll = f["heldout_one_step_nrmse"], f["heldout_rollout_error"]
    lines += [
        "",
        "## Held-out evidence",
        "",
        "| measure | nominal | corrected |",
        "|---|---|---|",
        f"| one-step NRMSE (1.0 = noise floor) | {one['before']:.3f} | {one['after']:.3f} |",
        f"| {roll['horizon_s']:.2g} s open-loop qpos RMS error | {roll['before']:.4g} | {roll['after']:.4g} |",
        "",
        "![residual heat map](residuals.png)",
        "",
        "![held-out overlay](overlay.png)",
        "",
        f"Corrected model: `{diagnosis.get('corrected_model', 'corrected_model.xml')}`.",
        "",
    ]
    (out / "report.md").write_text("\n".join(lines))
