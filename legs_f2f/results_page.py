"""The results page of a study run: ``docs/results.md`` and its figures, from eval outputs.

    python -m legs_f2f.results_page --run runs/NAME --out docs

Reads what the pipeline (:mod:`legs_f2f.reproduce`) left in ``runs/NAME`` (``study.json``,
``manifest.json``, ``eval/SCENE/GROUP/{results,unavailable}.json``) and writes:

    docs/results.md                       the tables: success k/n with a 95 % Wilson
                                          interval, execution time, failure reasons; the
                                          latency sweep; the ablations beside the paper's
                                          figures where the paper gives them; what is missing
    docs/figures/success_vs_latency.png   success against total latency, per sweep scene
    docs/figures/success_by_task.png      success per task and mode at the paper's latency

Only numbers found in the run are shown; a row the study asks for and the run lacks is
listed as missing with the reason the pipeline recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import statistics
import sys
from pathlib import Path

PAPER_ABLATIONS: dict[str, dict[str, tuple[int, int]]] = {
    "hammer_handover": {"f2f_ap": (15, 20), "no_contrastive": (10, 20), "no_heatmap": (6, 20)},
    "moving_banana": {"f2f_ap": (13, 20), "mf_umi": (11, 20), "no_future_state": (5, 20)},
}
"""The paper's ablation figures (successes, trials) that the study's issue quotes."""

ALL_SCENES = (
    "carrot_handover",
    "tape_measure_hold",
    "hammer_handover",
    "pullback_car",
    "moving_banana",
    "rolling_bottle",
)
ROW_NAMES = {
    "f2f_ap": "F2F-AP (full)",
    "low_frequency": "low-frequency inference",
    "low_contrastive": "low contrastive weight",
    "no_contrastive": "no contrastive loss",
    "no_heatmap": "no heatmap",
    "no_future_state": "no future state",
    "mf_umi": "MF-UMI",
    "green_lines": "green lines",
    "two_points": "two flow points",
}


class ResultsPageError(ValueError):
    """A run directory that is not a study run."""


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials (95 % for the default z).

    Returns:
        (low, high) in [0, 1]; (0, 1) for n = 0.
    """
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k = {k}, n = {n}")
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _successes(r: dict) -> int:
    return round(r["success_rate"] * r["episodes"])


def _cell(r: dict) -> str:
    k, n = _successes(r), r["episodes"]
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {k / n:.2f} [{lo:.2f}, {hi:.2f}]"


def _exe(r: dict) -> str:
    return "–" if r["mean_execution_time_s"] is None else f"{r['mean_execution_time_s']:.2f}"


def _fails(r: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items())) or "–"


def _total(r: dict) -> float:
    return round(sum(r["latency_s"].values()), 4)


def load_run(run: Path) -> dict:
    """Everything of a run the page shows.

    Returns:
        {study, manifest, groups: {(scene, group): {results, unavailable}},
        throughput: {(scene, group): the eval's throughput.json}, strip_scene: the scene
        whose video strips the page shows}.
    """
    from legs_f2f.reproduce import strip_scene_of

    run = Path(run)
    if not (run / "study.json").exists():
        raise ResultsPageError(f"{run} is no study run (no study.json; see legs_f2f.reproduce)")
    study = json.loads((run / "study.json").read_text())
    man_p = run / "manifest.json"
    manifest = json.loads(man_p.read_text()) if man_p.exists() else {"stages": {}}
    groups: dict[tuple[str, str], dict] = {}
    throughput: dict[tuple[str, str], dict] = {}
    for res in sorted((run / "eval").glob("*/*/results.json")):
        d = res.parent
        un, tp = d / "unavailable.json", d / "throughput.json"
        groups[(d.parent.name, d.name)] = {
            "results": json.loads(res.read_text()),
            "unavailable": json.loads(un.read_text()) if un.exists() else [],
        }
        if tp.exists():
            throughput[(d.parent.name, d.name)] = json.loads(tp.read_text())
    return {
        "study": study,
        "manifest": manifest,
        "groups": groups,
        "throughput": throughput,
        "strip_scene": strip_scene_of(study["sweep_scenes"], study["scenes"]),
    }


def _why_missing(data: dict, scene: str, group: str, mode: str | None = None) -> str:
    it = data["manifest"]["stages"].get("eval", {}).get(f"{scene}/{group}")
    if it is None:
        return "not evaluated yet"
    if mode is not None:
        for k, v in (it.get("unavailable") or {}).items():
            if k == mode or k.startswith(f"{mode} at"):
                return v
    if it.get("status") == "running":
        return "evaluation under way or stopped part-way (the next run of the stage goes on)"
    if it.get("status") != "done":
        return it.get("reason") or f"evaluation {it.get('status')}"
    return "not in the results"


def _reason(why: str) -> str:
    """A refusal's message without the policy's path and the list of valid specs, so that
    the same reason on several tasks reads once."""
    why = re.sub(r"^policy '[^']*': ", "", why)
    return re.sub(r"; valid: .*$", "", why)


def _missing_list(missing: dict[str, list[str]]) -> list[str]:
    """``reason -> ["scene what", ...]`` as a markdown list: one line per reason, the
    items grouped by scene."""
    if not missing:
        return []
    merged: dict[str, list[str]] = {}
    for why, items in missing.items():
        merged.setdefault(_reason(why), []).extend(items)
    out = ["", "Missing:", ""]
    for why, items in merged.items():
        by: dict[str, list[str]] = {}
        for it in items:
            scene, _, what = it.partition(" ")
            by.setdefault(scene, []).append(what)
        parts = [f"{s} {', '.join(w for w in ws if w)}".strip() for s, ws in by.items()]
        out.append(f"- {'; '.join(parts)}: {why}")
    return out


def _reference() -> dict:
    """The full study's settings (what the page measures a run against)."""
    from legs_f2f.reproduce import StudySettings

    return StudySettings().to_dict()


def _main_table(data: dict) -> list[str]:
    st, ref = data["study"], _reference()
    lines = [
        "| task | robot | mode | success k/n = rate [95 % CI] | exec. time [s] | failures |",
        "|---|---|---|---|---|---|",
    ]
    missing: dict[str, list[str]] = {}
    modes = list(dict.fromkeys([*ref["modes"], *st["modes"]]))
    for scene in [*st["scenes"], *(s for s in ALL_SCENES if s not in st["scenes"])]:
        if scene not in st["scenes"]:
            missing.setdefault("not in this run's scenes", []).append(scene)
            continue
        g = data["groups"].get((scene, "main"))
        rows = {r["mode"]: r for r in (g["results"] if g else [])}
        for m in modes:
            r = rows.get(m)
            if r is not None:
                lines.append(
                    f"| {scene} | {r['robot']} | {m} | {_cell(r)} | {_exe(r)} | {_fails(r)} |"
                )
                continue
            why = "not in this run's modes"
            if m in st["modes"]:
                why = _why_missing(data, scene, "main", m)
            missing.setdefault(why, []).append(f"{scene} `{m}`")
    return lines + _missing_list(missing)


def _open_loop_table(data: dict) -> list[str]:
    """Each checkpoint's open-loop check (the manifest's ``open_loop`` items): chunk error,
    first-action error and gripper error of sampled against demonstrated chunks on the
    held-out episodes, with the demonstrations' own step for scale."""
    items = data["manifest"]["stages"].get("open_loop", {})
    if not items:
        return ["No open-loop check in this run yet (the train stage makes it)."]
    lines = [
        "| task | checkpoint | chunk err [cm] | first action [cm] | step [cm] (demo) | "
        "jerk [cm] (demo) | gripper [mm] | held-out samples | closed loop (mode) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    scenes = list(data["study"]["scenes"])
    bundle = ("umi", "mf_umi", "vlash", "f2f_ap")

    def order(name: str) -> tuple:
        scene, _, v = name.partition("/")
        v = v.split("@")[0]
        return (scenes.index(scene) if scene in scenes else len(scenes), v not in bundle,
                bundle.index(v) if v in bundle else 0, v)  # fmt: skip

    for name in sorted(items, key=order):
        it = items[name]
        m = it.get("metrics")
        if it.get("status") != "done" or not m:
            continue
        scene, _, v = name.partition("/")
        lines.append(
            f"| {scene} | {v} | {m['chunk_err_cm']:.2f} | {m['first_action_err_cm']:.2f} | "
            f"{m['step_cm']:.2f} ({m['demo_step_cm']:.2f}) | {m['jerk_cm']:.2f} "
            f"({m['demo_jerk_cm']:.2f}) | {m['gripper_err_mm']:.1f} | {m['samples']} | "
            f"{_closed_loop_of(data, scene, v.split('@')[0])} |"
        )
    return lines


_MODE_OF = {"umi": "sync", "mf_umi": "mf_umi", "vlash": "vlash", "f2f_ap": "f2f"}
"""The main table's mode that runs each bundle checkpoint (``umi`` also runs
``naive_async`` and ``rtc``)."""


def _closed_loop_of(data: dict, scene: str, variant: str) -> str:
    """The closed-loop success of a checkpoint at the paper's latency: its main-table mode, or
    its ablation row (``–`` where not evaluated yet)."""
    mode = _MODE_OF.get(variant, "f2f")
    group = "main" if variant in _MODE_OF else f"ablation_{variant}"
    g = data["groups"].get((scene, group))
    r = next((r for r in (g["results"] if g else []) if r["mode"] == mode), None)
    return "–" if r is None else f"{_cell(r)} ({mode})"


def _sweep_table(data: dict) -> list[str]:
    st, ref = data["study"], _reference()
    lines = ["| task | mode | Δ total [s] | H | success k/n = rate [95 % CI] | exec. time [s] |"]
    lines.append("|---|---|---|---|---|---|")
    missing: dict[str, list[str]] = {}
    totals = sorted({*ref["sweep_total"], *st["sweep_total"]})
    cells: dict[str, dict[tuple[str, str], list[float]]] = {}
    modes = list(dict.fromkeys([*ref["sweep_modes"], *st["sweep_modes"]]))
    for scene in dict.fromkeys([*ref["sweep_scenes"], *st["sweep_scenes"]]):
        if scene not in st["scenes"]:
            missing.setdefault("not in this run's scenes", []).append(scene)
            continue
        g = data["groups"].get((scene, "sweep")) or {"results": [], "unavailable": []}
        got = {(r["mode"], round(_total(r), 3)): r for r in g["results"]}
        refused = {(u["mode"], round(_total(u), 3)): u["reason"] for u in g["unavailable"]}
        for m in modes:
            for x in totals:
                r = got.get((m, round(x, 3)))
                if r is not None:
                    h = f"{r['H']} ({r['H_latency']})" if "H_latency" in r else f"{r['H']}"
                    lines.append(f"| {scene} | {m} | {x:.3f} | {h} | {_cell(r)} | {_exe(r)} |")
                    continue
                why = refused.get((m, round(x, 3)))
                if why is None and (m not in st["sweep_modes"] or x not in st["sweep_total"]):
                    why = "not in this run's sweep"
                elif why is None:
                    why = _why_missing(data, scene, "sweep", m)
                cells.setdefault(why, {}).setdefault((scene, m), []).append(x)
    for why, by in cells.items():
        for (scene, m), xs in by.items():
            missing.setdefault(why, []).append(
                f"{scene} `{m}` at Δ {', '.join(f'{x:g}' for x in xs)} s"
            )
    return lines + _missing_list(missing)


def _ablation_table(data: dict) -> list[str]:
    st, ref = data["study"], _reference()
    mine = {s: list(r) for s, r in st["ablations"]}
    out: list[str] = []
    for scene, ref_rows in ref["ablations"]:
        rows = list(dict.fromkeys([*ref_rows, *mine.get(scene, [])]))
        out += [f"### {scene}", ""]
        if scene not in st["scenes"]:
            out += [f"Missing: {scene} is not in this run's scenes.", ""]
            continue
        paper = PAPER_ABLATIONS.get(scene, {})
        out += ["| row | ours: success k/n = rate [95 % CI] | exec. time [s] | paper |"]
        out += ["|---|---|---|---|"]
        g_main = data["groups"].get((scene, "main")) or {"results": []}
        main = {r["mode"]: r for r in g_main["results"]}
        missing: dict[str, list[str]] = {}
        for row in ("f2f_ap", *rows):
            if row == "f2f_ap":
                r, why = main.get("f2f"), _why_missing(data, scene, "main", "f2f")
            elif row == "mf_umi":
                r, why = main.get("mf_umi"), _why_missing(data, scene, "main", "mf_umi")
                if "mf_umi" not in st["modes"]:
                    why = "not in this run's modes"
            elif row not in mine.get(scene, []):
                r, why = None, "not in this run's ablation rows"
            else:
                g = data["groups"].get((scene, f"ablation_{row}"))
                r = g["results"][0] if g and g["results"] else None
                why = _why_missing(data, scene, f"ablation_{row}", "f2f")
            p = paper.get(row)
            ps = f"{p[0]}/{p[1]} = {p[0] / p[1]:.2f}" if p else "–"
            name = ROW_NAMES.get(row, row)
            if r is None:
                missing.setdefault(why, []).append(f"{scene} {name}")
                out.append(f"| {name} | missing | – | {ps} |")
            else:
                out.append(f"| {name} | {_cell(r)} | {_exe(r)} | {ps} |")
        out += [*_missing_list(missing), ""]
    return out


LEARNED_BASELINES = ("sync", "naive_async", "rtc", "mf_umi", "vlash")


def _rate(r: dict) -> str:
    k, n = _successes(r), r["episodes"]
    lo, hi = wilson(k, n)
    return f"{k / n:.2f} [{lo:.2f}, {hi:.2f}]"


def _sep(a: dict, b: dict) -> str:
    """Whether the 95 % intervals of two rows overlap."""
    la, ha = wilson(_successes(a), a["episodes"])
    lb, hb = wilson(_successes(b), b["episodes"])
    return "intervals separate" if ha < lb or hb < la else "intervals overlap"


def _goals(data: dict) -> list[str]:
    """The issue's goals, each checked on this run's numbers (or missing, with why)."""
    st = data["study"]
    main = {
        (s, r["mode"]): r for (s, g), v in data["groups"].items() if g == "main"
        for r in v["results"]
    }  # fmt: skip
    out = []

    def get(scene: str, mode: str) -> dict | None:
        return main.get((scene, mode))

    def absent(scene: str) -> str:
        return "not in this run's scenes" if scene not in st["scenes"] else "not evaluated"

    # 1. F2F-AP the best learned mode on every task
    for scene in st["scenes"]:
        f = get(scene, "f2f")
        others = [r for m in LEARNED_BASELINES if (r := get(scene, m)) is not None]
        if f is None or not others:
            out.append(f"- {scene}: F2F-AP best learned mode: missing (no f2f or no baseline)")
            continue
        best = max(others, key=lambda r: r["success_rate"])
        fr, br = f["success_rate"], best["success_rate"]
        if fr == 0.0 and br == 0.0:
            verdict = "does not hold: no learned mode succeeds"
        elif fr >= br:
            verdict = "holds" + (f" (tied with {best['mode']})" if fr == br else "")
        else:
            verdict = "does not hold"
        out.append(
            f"- {scene}: F2F-AP best learned mode: {verdict} "
            f"(f2f {_rate(f)}; best baseline {best['mode']} {_rate(best)}; {_sep(f, best)})"
        )
    # 2. ≥ 20 points above vlash and naive_async
    for scene in ("moving_banana", "pullback_car"):
        f = get(scene, "f2f")
        for m in ("vlash", "naive_async"):
            b = get(scene, m)
            if f is None or b is None:
                out.append(f"- {scene}: f2f ≥ {m} + 0.20: missing ({absent(scene)})")
                continue
            d = f["success_rate"] - b["success_rate"]
            out.append(
                f"- {scene}: f2f ≥ {m} + 0.20: {'holds' if d >= 0.2 else 'does not hold'} "
                f"({d:+.2f}: {_rate(f)} vs {_rate(b)})"
            )
    # 3. within 10 points of the flow-oracle
    for scene in st["scenes"]:
        f, o = get(scene, "f2f"), get(scene, "oracle")
        if f is None or o is None:
            why = _reason(_why_missing(data, scene, "main", "oracle" if o is None else "f2f"))
            out.append(f"- {scene}: f2f within 0.10 of the oracle: missing ({why})")
            continue
        d = o["success_rate"] - f["success_rate"]
        verdict = "holds" if d <= 0.1 else "does not hold"
        if o["success_rate"] == 0.0 and f["success_rate"] == 0.0:
            verdict = "holds only vacuously (neither succeeds)"
        out.append(
            f"- {scene}: f2f within 0.10 of the oracle: {verdict} ({_rate(f)} vs {_rate(o)})"
        )
    # 4. carrot handover ≥ 0.90, execution time ≤ 0.8 × naive async's
    f, b = get("carrot_handover", "f2f"), get("carrot_handover", "naive_async")
    if f is None or b is None:
        out.append(
            "- carrot_handover: f2f ≥ 0.90, exec. time ≤ 0.8 × naive_async's: missing "
            f"({absent('carrot_handover')})"
        )
    else:
        te, tb = f["mean_execution_time_s"], b["mean_execution_time_s"]
        t_ok = te is not None and tb is not None and te <= 0.8 * tb
        ok = f["success_rate"] >= 0.9 and t_ok
        times = (
            "no successful episode to time"
            if te is None or tb is None
            else (f"{te:.2f} s vs {tb:.2f} s")
        )
        out.append(
            f"- carrot_handover: f2f ≥ 0.90, exec. time ≤ 0.8 × naive_async's: "
            f"{'holds' if ok else 'does not hold'} (f2f {_rate(f)}; {times})"
        )
    # 5. every ablation below the full model
    for scene, rows in st["ablations"]:
        full = get(scene, "f2f")
        for row in rows:
            if row == "mf_umi":
                r = get(scene, "mf_umi")
            else:
                g = data["groups"].get((scene, f"ablation_{row}"))
                r = g["results"][0] if g and g["results"] else None
            name = ROW_NAMES.get(row, row)
            if full is None or r is None:
                out.append(f"- {scene}: {name} below the full model: missing ({absent(scene)})")
                continue
            below = r["success_rate"] < full["success_rate"]
            out.append(
                f"- {scene}: {name} below the full model: "
                f"{'holds' if below else 'does not hold'} ({_rate(r)} vs {_rate(full)}; "
                f"{_sep(r, full)})"
            )
    # 6. throughput
    tps = []
    for (scene, g), _ in data["groups"].items():
        tp = data.get("throughput", {}).get((scene, g))
        if tp:
            tps.append((tp["episodes_per_min_per_worker"], f"{scene}/{g}", tp))
    if tps:
        lo = min(tps)
        med = statistics.median(t[0] for t in tps)
        out.append(
            f"- learned evaluation ≥ 5 episodes/min per worker: "
            f"{'holds' if lo[0] >= 5 else 'does not hold'} (slowest {lo[1]}: {lo[0]:.1f} per "
            f"worker over {lo[2]['episodes']} episodes, {lo[2]['workers']} worker(s); median "
            f"{med:.1f} and fastest {max(tps)[0]:.1f} over {len(tps)} evaluations, each "
            "measured over the episodes its last run added, on a machine shared with the "
            "study's other work; episode length and machine load set it)"
        )
    else:
        out.append("- learned evaluation ≥ 5 episodes/min per worker: missing (no throughput)")
    return out


def plot_sweep(data: dict, path: Path) -> bool:
    """Success against total latency with 95 % intervals; False if there is no sweep."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(s, g) for (s, grp), g in sorted(data["groups"].items()) if grp == "sweep"]
    if not panels:
        return False
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    for ax, (scene, g) in zip(axes[0], panels, strict=True):
        for m in dict.fromkeys(r["mode"] for r in g["results"]):
            rs = sorted((r for r in g["results"] if r["mode"] == m), key=_total)
            x = [_total(r) for r in rs]
            y = [r["success_rate"] for r in rs]
            ci = [wilson(_successes(r), r["episodes"]) for r in rs]
            err = [[v - c[0] for v, c in zip(y, ci, strict=True)]]
            err += [[c[1] - v for v, c in zip(y, ci, strict=True)]]
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=m)
        ax.set(title=scene, xlabel="total latency Δ [s]", ylabel="success rate", ylim=(-0.05, 1.05))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_tasks(data: dict, path: Path) -> bool:
    """Success per task and mode at the paper's latency (95 % intervals); False if none."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [(s, r) for (s, grp), g in sorted(data["groups"].items()) if grp == "main"
            for r in g["results"]]  # fmt: skip
    if not rows:
        return False
    scenes = list(dict.fromkeys(s for s, _ in rows))
    modes = [m for m in data["study"]["modes"] if any(r["mode"] == m for _, r in rows)]
    w = 0.8 / max(1, len(modes))
    fig, ax = plt.subplots(figsize=(min(12.0, 2.0 + 1.6 * len(scenes)), 4.0))
    for j, m in enumerate(modes):
        xs, ys, lo, hi = [], [], [], []
        for i, s in enumerate(scenes):
            r = next((r for sc, r in rows if sc == s and r["mode"] == m), None)
            if r is None:
                continue
            a, b = wilson(_successes(r), r["episodes"])
            xs.append(i + (j - (len(modes) - 1) / 2) * w)
            ys.append(r["success_rate"])
            lo.append(r["success_rate"] - a)
            hi.append(b - r["success_rate"])
        ax.bar(xs, ys, w, yerr=[lo, hi], capsize=2, label=m)
    ax.set_xticks(np.arange(len(scenes)), scenes, rotation=15)
    ax.set(ylabel="success rate", ylim=(0, 1.05), title="success at the paper's latency")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=min(4, len(modes)))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _backends_said(data: dict) -> str:
    """The controller QP backends the run's cells were evaluated with, as the settings line
    says them ("" when no cell ran a robot's controller)."""
    used = sorted(
        {
            r.get("qp_backend", "placo")
            for g in data["groups"].values()
            for r in g["results"]
            if r.get("robot") != "gripper"
        }
    )
    if not used:
        return ""
    if len(used) == 1:
        return f", controller QP backend `{used[0]}`"
    return ", controller QP backends " + ", ".join(f"`{b}`" for b in used) + " (cells differ)"


def render_page(data: dict, run: Path, figures: dict[str, bool]) -> str:
    """The markdown of the page (figures: which PNGs were written)."""
    st = data["study"]
    from legs_f2f.reproduce import TINY

    robot = st["eval_robot"] or "each task's own"
    tiny = all(st.get(k) == v for k, v in TINY.to_dict().items())
    lines = [
        "# Results: the paper's study in simulation",
        "",
        f"Generated by `python -m legs_f2f.reproduce ... --stages ...,page` from the run "
        f"`{run}` (scenes: {', '.join(st['scenes'])}). Every number below is read from that "
        "run's evaluation outputs; rows the study asks for and the run lacks are listed as "
        "missing. Success is k/n with its 95 % Wilson interval; execution time is the mean "
        "over successful episodes, from the first action to success.",
        "",
    ]
    if tiny:
        lines += [
            "**This page comes from the `--tiny` settings** (a handful of demonstrations, two "
            "optimiser steps, one short episode per cell): it shows that the pipeline runs "
            "end to end; its numbers say nothing about the method.",
            "",
        ]
    lines += [
        f"Settings: {st['collect_episodes']} demonstrations per task at {st['collect_size']}², "
        f"Flow2Future {st['flow_steps']} steps, policies {st['train_steps']} steps each"
        + (
            f" after {st['dagger_rounds']} DAgger round(s) of {st['dagger_episodes']} relabelled "
            f"episodes per learner ({', '.join(st['dagger_learners'])}); "
            if st.get("dagger_rounds")
            else "; "
        )
        + f"{st['eval_episodes']} evaluation episodes per cell from seed {st['eval_seed']}"
        + (
            f" ({st['sweep_episodes']} per cell of the latency sweep), "
            if st.get("sweep_episodes")
            else ", "
        )
        + f"latency {st['latency']} s (obs, inference, controller), robot "
        f"{robot}{_backends_said(data)}.",
        "",
        "## Comparison at the paper's latency",
        "",
        *_main_table(data),
        "",
    ]
    if figures.get("tasks"):
        lines += ["![success per task](figures/success_by_task.png)", ""]
    lines += [
        "## Open loop: sampled against demonstrated chunks",
        "",
        "Before any closed-loop episode, each checkpoint samples one chunk at evenly spaced "
        "frames of the episodes its training held out, seeing what it saw in training, and "
        "the chunk is compared with the demonstration's (mean over the chunk of the position "
        "error; the first action; the commanded gripper width). Step and jerk of the sampled "
        "chunks beside the demonstrations' show whether the samples are smooth.",
        "",
        *_open_loop_table(data),
        "",
    ]
    lines += ["## Latency sweep", ""]
    lines += [
        "The future-aware variants are trained for one H (4 steps at 10 Hz). Across the "
        "sweep, `vlash` and `f2f` keep planning with it, as a policy deployed at another "
        "latency would: each chunk is anchored at s(t+4δt) and stamped from there, while it "
        "takes effect after the true delay (actions stamped in the past are dropped; a gap is "
        "bridged by the running chunk). H gives the planned H and, in brackets where it "
        "differs, the latency's; `naive_async` plans with none. A cell the policy refuses is "
        "listed below.",
        "",
        *_sweep_table(data),
        "",
    ]
    if figures.get("sweep"):
        lines += ["![success against latency](figures/success_vs_latency.png)", ""]
    lines += ["## Ablations", "", *_ablation_table(data)]
    lines += ["## Video strips", "", *_strips_section(data, figures.get("strips", {}))]
    lines += [
        "## The issue's goals on these numbers",
        "",
        "Each goal checked mechanically on the tables above (rates with their 95 % "
        f"intervals); at {st['eval_episodes']} episodes per cell a rate of 0.5 has the "
        f"interval [{wilson(st['eval_episodes'] // 2, st['eval_episodes'])[0]:.2f}, "
        f"{wilson(st['eval_episodes'] // 2, st['eval_episodes'])[1]:.2f}], so a verdict is "
        "only as strong as its interval: two rates whose intervals overlap are not told apart "
        "by this run.",
        "",
        *_goals(data),
        "",
    ]
    return "\n".join(lines)


def _strips_section(data: dict, written: dict[str, str]) -> list[str]:
    """One strip per mode (top: third person, bottom: the wrist view the mode's policy saw,
    ô(t+H) in ``f2f``), with the episode's outcome; the modes without one are listed."""
    ref = _reference()
    items = data["manifest"]["stages"].get("strips", {})
    modes = list(dict.fromkeys([*ref["modes"], *data["study"]["modes"]]))
    out = [
        "Each strip: evaluation episode `eval_seed` of one task, six frames evenly spaced "
        "over the episode; top row the third-person camera, bottom row the wrist camera "
        "(in `f2f`: ô(t+H), the frame with the Flow2Future flow painted on it).",
        "",
    ]
    missing: dict[str, list[str]] = {}
    for m in modes:
        key = f"{data['strip_scene']}/{m}"
        hit = (key, items[key]) if key in items else None
        if hit is None or m not in written:
            why = "no strip recorded"
            evals = data["manifest"]["stages"].get("eval", {})
            if any(m in (it.get("unavailable") or {}) for it in evals.values()):
                why = "the mode is unavailable (its reason is under the comparison)"
            missing.setdefault(why, []).append(f"`{m}`")
            continue
        (key, info), rel = hit, written[m]
        verdict = "success" if info["success"] else f"failure: {info['failure']}"
        out += [
            f"**{m}** ({key.split('/')[0]}, seed {info['seed']}, {verdict}; wrist view "
            f"{info['wrist']}; t = {', '.join(f'{t:g}' for t in info['times_s'])} s)",
            "",
            f"![{m}]({rel})",
            "",
        ]
    if missing:
        out += ["Missing:", ""] + [f"- {', '.join(v)}: {k}" for k, v in missing.items()] + [""]
    return out


def write_page(run: Path, out: Path) -> list[Path]:
    """Write ``out/results.md`` and ``out/figures/*.png`` from the run; returns the paths."""
    run, out = Path(run), Path(out)
    data = load_run(run)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    figs: dict = {
        "sweep": plot_sweep(data, fig_dir / "success_vs_latency.png"),
        "tasks": plot_tasks(data, fig_dir / "success_by_task.png"),
        "strips": {},
    }
    for key, info in data["manifest"]["stages"].get("strips", {}).items():
        src = Path(info.get("path", ""))
        if key.split("/")[0] != data["strip_scene"]:
            continue  # another scene's strips (the study shows one scene's)
        if info.get("status") == "done" and src.exists():
            m = key.split("/")[-1]
            dst = fig_dir / f"strip_{m}.png"
            shutil.copyfile(src, dst)
            figs["strips"][m] = f"figures/{dst.name}"
            written.append(dst)
    if figs["sweep"]:
        written.append(fig_dir / "success_vs_latency.png")
    if figs["tasks"]:
        written.append(fig_dir / "success_by_task.png")
    try:
        shown = run.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        shown = run
    text = render_page(data, shown, figs).replace(str(run.resolve()), str(shown))
    (out / "results.md").write_text(text)
    return [out / "results.md", *written]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m legs_f2f.results_page", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--run", type=Path, required=True, help="the study run (runs/NAME)")
    ap.add_argument("--out", type=Path, default=Path("docs"), help="page directory")
    a = ap.parse_args(argv)
    try:
        paths = write_page(a.run, a.out)
    except ResultsPageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print((a.out / "results.md").read_text())
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "PAPER_ABLATIONS",
    "ResultsPageError",
    "load_run",
    "main",
    "plot_sweep",
    "plot_tasks",
    "render_page",
    "wilson",
    "write_page",
]
