"""Dataset characterization, as the paper's Sec. IV-A: Fig. 5(a), Fig. 5(b), Fig. 6 and its numbers.

``toolgrasp evaluate dataset``: :func:`run_dataset_report` loads trial tables, :func:`dataset_report`
writes figures (PNG), CSV and markdown tables and ``dataset.md`` / ``dataset.json`` into a
directory and returns the key numbers.

Denominators (the paper's robot executed all 600 D1 trials; in our world some actions are
*unavailable* - no collision-free tool path - and a few are *invalid*):

* trials "start graspable": over trials whose before-state was perceived (all trials in practice);
* "rescued" (not graspable -> graspable): over *all* non-graspable starts (an unavailable action
  leaves the object as it was, so it did not make it graspable) and over *executed* (ok) ones;
* "destroyed" (graspable -> not): over all trials, as the paper's 54/600, and over executed ones;
* a configuration (dataset, object, position, orientation) is graspable when a strict majority of
  its trials with a known before-state start graspable (a tie is not graspable), and rescued when at
  least one ok trial ends graspable. A non-graspable configuration none of whose actions was executed
  (or whose after-states are all missing) is counted apart from one whose executed actions all
  failed; both count as "unrescuable" against the paper's 18.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from toolgrasp_cli.analysis import paper
from toolgrasp_cli.analysis.markdown import markdown_table
from toolgrasp_cli.state import STATE_FIELDS, state_difference

__all__ = [
    "ACTION_NAMES",
    "FIG5A_CATEGORIES",
    "FIG5B_CATEGORIES",
    "OBJECT_ORDER",
    "configuration_table",
    "dataset_report",
    "effects_table",
    "fig5a_table",
    "fig5b_table",
    "normalize_reason",
    "run_dataset_report",
    "trial_categories",
]

OBJECT_ORDER: tuple[str, ...] = ("crayons", "pencils", "book", "cat_food", "bath_toy")
"""The paper's five objects in its order (tables follow the data's own order, see ``_objects``)."""
ACTION_NAMES: dict[str, str] = {
    "a1": "front center push",
    "a2": "front side push R",
    "a3": "front side push L",
    "a4": "side corner push R",
    "a5": "side corner push L",
    "a6": "side surface push R",
    "a7": "side surface push L",
    "a8": "top pull",
    "a9": "top side pull R",
    "a10": "top side pull L",
}
FIG5A_CATEGORIES: tuple[str, ...] = (
    "graspable -> graspable",
    "graspable -> not",
    "not -> graspable",
    "not -> not",
    "unavailable",
    "invalid",
    "unknown",
)
"""Per-trial categories of Fig. 5(a); "unknown": a before- or after-label is missing."""
FIG5B_CATEGORIES: tuple[str, ...] = (
    "graspable",
    "not graspable, rescued",
    "not graspable, no action rescues",
    "not graspable, no action executed",
    "unknown",
)
"""Per-configuration categories of Fig. 5(b)."""
_COLORS = ("#2ca02c", "#ff7f0e", "#1f77b4", "#d62728", "#9e9e9e", "#4d4d4d", "#d9d9d9")
_B_COLORS = ("#2ca02c", "#1f77b4", "#d62728", "#9e9e9e", "#d9d9d9")
_CONFIG = ["dataset", "object", "position", "orientation"]
_OPTIONAL: dict[str, Any] = {
    "dataset": "?",
    "position": -1,
    "orientation": -1,
    "reason": "",
    **{f: np.nan for f in STATE_FIELDS},
    **{f"{f}_after": np.nan for f in STATE_FIELDS},
}


# --------------------------------------------------------------------------- tables
def _mask(s: pd.Series, value: bool) -> np.ndarray:
    """Rows where a (nullable) boolean column equals ``value``; missing counts as neither."""
    return s.astype("boolean").eq(value).fillna(False).to_numpy(dtype=bool)


def _objects(values: Any) -> list[str]:
    """Objects in the order the data first has them: trials are stored in grid order, so this
    is the grid's (the config's) order, whatever objects it holds, not a fixed list."""
    return [str(v) for v in pd.unique(pd.Series(values))]


def _action_order(values: Any) -> list[str]:
    return sorted(
        {str(v) for v in values}, key=lambda a: (int(a[1:]) if a[1:].isdigit() else 99, a)
    )


def _prepare(df: pd.DataFrame) -> pd.DataFrame:
    """A copy with every column this analysis reads (missing ones filled as missing)."""
    if len(df) == 0:
        raise ValueError("empty dataset: no trials to characterize")
    missing = {"object", "action", "status"} - set(df.columns)
    if missing:
        raise ValueError(f"trial table lacks required columns: {', '.join(sorted(missing))}")
    d = df.copy()
    for col, default in _OPTIONAL.items():
        if col not in d:
            d[col] = default
    for col in ("graspable", "graspable_after"):
        d[col] = d[col].astype("boolean") if col in d else pd.array([pd.NA] * len(d), "boolean")
    d["reason"] = d["reason"].fillna("").astype(str)
    return d


def normalize_reason(reason: str) -> str:
    """An unavailability reason without its pose/segment index (``"pose 0: tool hits ceiling"``
    -> ``"tool hits ceiling"``) and without the path fraction, so that equal causes group."""
    r = re.sub(r"^(pose \d+|segment \d+-\d+):\s*", "", str(reason).strip())
    return re.sub(r"\s+at \d+(\.\d+)?%$", "", r)


def trial_categories(df: pd.DataFrame) -> pd.Series:
    """Fig. 5(a): each trial's category (graspable before -> after, or its non-ok status)."""
    d = _prepare(df)
    g0t, g0f = _mask(d["graspable"], True), _mask(d["graspable"], False)
    g1t, g1f = _mask(d["graspable_after"], True), _mask(d["graspable_after"], False)
    ok = (d["status"] == "ok").to_numpy()
    cat = np.full(len(d), "unknown", dtype=object)
    for name, m in zip(
        FIG5A_CATEGORIES[:4], (g0t & g1t, g0t & g1f, g0f & g1t, g0f & g1f), strict=True
    ):
        cat[ok & m] = name
    for status in ("unavailable", "invalid"):
        cat[(d["status"] == status).to_numpy()] = status
    other = ~ok & ~d["status"].isin(["unavailable", "invalid"]).to_numpy()
    cat[other] = "invalid"  # any other non-ok status: the trial did not yield a usable s'
    return pd.Series(cat, index=d.index, name="category")


def fig5a_table(df: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5(a): trial counts per object (rows) and category (columns), with a total column."""
    d = _prepare(df)
    t = pd.crosstab(d["object"], trial_categories(d)).reindex(
        index=_objects(d["object"]), columns=list(FIG5A_CATEGORIES), fill_value=0
    )
    t["total"] = t.sum(axis=1)
    t.index.name = "object"
    return t.astype(int)


def configuration_table(df: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5(b) per configuration: majority graspability before, whether some action rescues it."""
    d = _prepare(df)
    d["_g0"] = _mask(d["graspable"], True)
    d["_known0"] = d["graspable"].notna().to_numpy()
    ok = (d["status"] == "ok").to_numpy()
    d["_ok"] = ok
    d["_known1"] = ok & d["graspable_after"].notna().to_numpy()
    d["_g1"] = ok & _mask(d["graspable_after"], True)
    d["_strict"] = d["_g1"] & _mask(d["graspable"], False)
    agg = d.groupby(_CONFIG, sort=False, dropna=False).agg(
        n_trials=("status", "size"),
        n_before_known=("_known0", "sum"),
        n_graspable_before=("_g0", "sum"),
        n_ok=("_ok", "sum"),
        n_after_known=("_known1", "sum"),
        n_graspable_after=("_g1", "sum"),
        n_rescues_strict=("_strict", "sum"),
    )
    agg = agg.reset_index()
    graspable = 2 * agg["n_graspable_before"] > agg["n_before_known"]
    cat = np.where(
        agg["n_graspable_after"] > 0,
        FIG5B_CATEGORIES[1],
        np.where(agg["n_after_known"] > 0, FIG5B_CATEGORIES[2], FIG5B_CATEGORIES[3]),
    )
    cat = np.where(graspable, FIG5B_CATEGORIES[0], cat)
    agg["graspable_before"] = graspable
    agg["category"] = np.where(agg["n_before_known"] == 0, "unknown", cat)
    order = {o: i for i, o in enumerate(_objects(agg["object"]))}
    agg = agg.sort_values(
        ["dataset", "object", "position", "orientation"],
        key=lambda c: c.map(order) if c.name == "object" else c,
    )
    return agg.reset_index(drop=True)


def fig5b_table(configs: pd.DataFrame) -> pd.DataFrame:
    """Fig. 5(b): configuration counts per object and category, from :func:`configuration_table`."""
    t = pd.crosstab(configs["object"], configs["category"]).reindex(
        index=_objects(configs["object"]),
        columns=list(FIG5B_CATEGORIES),
        fill_value=0,
    )
    t["unrescuable"] = t[FIG5B_CATEGORIES[2]] + t[FIG5B_CATEGORIES[3]]
    t["total"] = t[list(FIG5B_CATEGORIES)].sum(axis=1)
    t.index.name = "object"
    return t.astype(int)


def effects_table(df: pd.DataFrame) -> pd.DataFrame:
    """Fig. 6: mean and sample std (ddof=1) of the x, y (mm) and theta (deg, wrapped) changes per
    action, over ok trials with both states perceived."""
    d = _prepare(df)
    before = d[list(STATE_FIELDS)].to_numpy(float)
    after = d[[f"{f}_after" for f in STATE_FIELDS]].to_numpy(float)
    e = state_difference(after, before)[:, :3] * np.array([1000.0, 1000.0, 180.0 / np.pi])
    use = (d["status"] == "ok").to_numpy() & np.isfinite(e).all(axis=1)
    eff = pd.DataFrame(e[use], columns=["dx_mm", "dy_mm", "dtheta_deg"])
    eff["action"] = d["action"].astype(str).to_numpy()[use]
    actions = _action_order(d["action"])
    g = eff.groupby("action")
    out = pd.DataFrame({"n": g.size()}).reindex(actions, fill_value=0)
    for c in ("dx_mm", "dy_mm", "dtheta_deg"):
        out[f"{c}_mean"] = g[c].mean().reindex(actions)
        out[f"{c}_std"] = g[c].std(ddof=1).reindex(actions)
    out.insert(0, "name", [ACTION_NAMES.get(a, a) for a in actions])
    out.index.name = "action"
    return out


def _top_reason(reasons: pd.Series) -> str:
    counts = reasons.map(normalize_reason).value_counts()
    return str(counts.index[0]) if len(counts) else ""


def _action_status_table(d: pd.DataFrame) -> pd.DataFrame:
    """Per action: trials by status and the most frequent unavailability reason."""
    actions = _action_order(d["action"])
    t = pd.crosstab(d["action"].astype(str), d["status"]).reindex(actions, fill_value=0)
    for s in ("ok", "unavailable", "invalid"):
        t[s] = t[s] if s in t else 0
    t = t[["ok", "unavailable", "invalid"]].astype(int)
    un = d[d["status"] == "unavailable"]
    top = un.groupby(un["action"].astype(str))["reason"].agg(_top_reason)
    t["top_unavailable_reason"] = top.reindex(actions).fillna("")
    t.insert(0, "name", [ACTION_NAMES.get(a, a) for a in actions])
    t.index.name = "action"
    return t


# --------------------------------------------------------------------------- summary
def hidden_faces_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per object: perceived boxes with a face the camera could not see (before and after the
    action), the ok trials that keeps out of training, and how often each face was hidden."""
    d = _prepare(df)
    rows = []
    for obj in _objects(d["object"]):
        g = d[d["object"] == obj]
        before, after = (
            g[c].fillna("").astype(str) if c in g else pd.Series("", index=g.index)
            for c in ("hidden", "hidden_after")
        )
        either = ((before != "") | (after != "")).to_numpy()
        faces = pd.concat([before, after]).str.split(",").explode()
        rows.append(
            {
                "object": obj,
                "trials": len(g),
                "hidden before": int((before != "").sum()),
                "hidden after": int((after != "").sum()),
                "kept out of training": int((either & (g["status"] == "ok").to_numpy()).sum()),
                **{f: int((faces == f).sum()) for f in ("top", "+d", "-d", "+w", "-w")},
            }
        )
    return pd.DataFrame(rows).set_index("object")


def _frac(count: int, total: int) -> dict[str, Any]:
    return {"count": int(count), "total": int(total), "fraction": count / total if total else None}


def _summary(d: pd.DataFrame, configs: pd.DataFrame, b: pd.DataFrame) -> dict[str, Any]:
    """The Sec. IV-A numbers with the denominators of the module docstring."""
    ok = (d["status"] == "ok").to_numpy()
    g0t, g0f = _mask(d["graspable"], True), _mask(d["graspable"], False)
    g1t, g1f = _mask(d["graspable_after"], True), _mask(d["graspable_after"], False)
    known0 = g0t | g0f
    exe = ok & known0 & (g1t | g1f)
    reasons = d.loc[d["status"] != "ok", ["status", "reason"]]
    top = {
        s: [
            [r, int(n)]
            for r, n in reasons.loc[reasons["status"] == s, "reason"]
            .map(normalize_reason)
            .value_counts()
            .head(10)
            .items()
        ]
        for s in ("unavailable", "invalid")
    }
    return {
        "n_trials": len(d),
        "datasets": {str(k): int(v) for k, v in d["dataset"].value_counts().sort_index().items()},
        "status": {str(k): int(v) for k, v in d["status"].value_counts().items()},
        "start_graspable": {
            "over_all": _frac(g0t.sum(), known0.sum()),
            "over_ok": _frac((g0t & exe).sum(), exe.sum()),
        },
        "rescued": {
            "over_all": _frac((g0f & ok & g1t).sum(), g0f.sum()),
            "over_ok": _frac((g0f & exe & g1t).sum(), (g0f & exe).sum()),
        },
        "destroyed": {
            "over_all": _frac((g0t & ok & g1f).sum(), known0.sum()),
            "over_ok": _frac((g0t & exe & g1f).sum(), exe.sum()),
            "over_ok_graspable_starts": _frac((g0t & exe & g1f).sum(), (g0t & exe).sum()),
        },
        "configurations": len(configs),
        "unrescuable": {str(k): int(v) for k, v in b["unrescuable"].items()}
        | {"total": int(b["unrescuable"].sum())},
        "unrescuable_no_action_executed": int(b[FIG5B_CATEGORIES[3]].sum()),
        "rescued_only_by_graspable_start_trials": int(
            (
                (configs["category"] == FIG5B_CATEGORIES[1]) & (configs["n_rescues_strict"] == 0)
            ).sum()
        ),
        "top_reasons": top,
    }


# --------------------------------------------------------------------------- figures
def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def _stacked(
    table: pd.DataFrame,
    cats: Sequence[str],
    colors: Sequence[str],
    ylabel: str,
    title: str,
    path: Path,
) -> Path:
    fig = Figure(figsize=(8.5, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(table))
    bottom = np.zeros(len(table))
    for cat, color in zip(cats, colors, strict=False):
        v = table[cat].to_numpy(float)
        if cat == "unknown" and not v.any():
            continue
        ax.bar(x, v, 0.6, bottom=bottom, color=color, label=cat, edgecolor="white")
        for xi, (vi, b0) in enumerate(zip(v, bottom, strict=True)):
            if vi >= 0.04 * max(1.0, float(table["total"].max())):
                ax.text(xi, b0 + vi / 2, str(int(vi)), ha="center", va="center", fontsize=8)
        bottom += v
    ax.set_xticks(x, [str(o).replace("_", " ") for o in table.index])
    ax.set_xlabel("object")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return _save(fig, path)


def _fig6(eff: pd.DataFrame, path: Path) -> Path:
    fig = Figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(eff))
    labels = (("dx_mm", "Δx (mm)"), ("dy_mm", "Δy (mm)"), ("dtheta_deg", "Δθ (deg)"))
    for i, (col, lab) in enumerate(labels):
        ax.bar(
            x + (i - 1) * 0.27,
            eff[f"{col}_mean"].fillna(0.0),
            0.27,
            label=lab,
            yerr=eff[f"{col}_std"].fillna(0.0),
            capsize=2,
            color=_COLORS[[2, 0, 1][i]],
        )
    ax.axhline(0.0, color="black", linewidth=0.8)
    ticks = [f"{a}\n{n}\n(n={k})" for a, n, k in zip(eff.index, eff["name"], eff["n"], strict=True)]
    ax.set_xticks(
        x, [t.replace(" push", "\npush").replace(" pull", "\npull") for t in ticks], fontsize=7
    )
    ax.set_xlabel("action")
    ax.set_ylabel("change s' - s (x, y: mm; θ: deg)")
    ax.set_title("Fig. 6: effect of each action (mean ± std over executed trials)", fontsize=10)
    if not eff["n"].any():
        ax.text(0.5, 0.5, "no executed trial with both states", transform=ax.transAxes, ha="center")
    ax.legend(fontsize=8)
    return _save(fig, path)


# --------------------------------------------------------------------------- markdown
def _md(df: pd.DataFrame, index: bool = True) -> str:
    """The dataset report's tables: the index as columns, floats to 0.1, missing as a dash."""
    return markdown_table(df.reset_index() if index else df, float_format=".1f", missing="–") + "\n"


def _effects_cells(eff: pd.DataFrame) -> pd.DataFrame:
    """Fig. 6 as ``mean ± std`` cells for the markdown report."""
    t = eff[["name", "n"]].reset_index()
    for c, lab in (("dx_mm", "Δx (mm)"), ("dy_mm", "Δy (mm)"), ("dtheta_deg", "Δθ (deg)")):
        m, sd = eff[f"{c}_mean"].to_numpy(), eff[f"{c}_std"].to_numpy()
        t[lab] = [
            "–" if np.isnan(a) else f"{a:+.1f}" + ("" if np.isnan(b) else f" ± {b:.1f}")
            for a, b in zip(m, sd, strict=True)
        ]
    return t


def _pct(f: dict[str, Any]) -> str:
    return (
        "–" if f["fraction"] is None else f"{100 * f['fraction']:.1f}% ({f['count']}/{f['total']})"
    )


def _paper_rows(s: dict[str, Any]) -> pd.DataFrame:
    p_un = paper.D1_CONFIGURATIONS_WITHOUT_ONE_STEP_RESCUE
    un = s["unrescuable"]
    rows = [
        ("trials", str(paper.DATASETS["d1"]["total"]), str(s["n_trials"])),
        (
            "executed (ok) trials",
            f"{paper.DATASETS['d1']['total']} (all)",
            str(s["status"].get("ok", 0)),
        ),
    ]
    for key, pv, note in (
        ("start_graspable", paper.D1_START_GRASPABLE, "trials starting graspable"),
        ("rescued", paper.D1_RESCUED, "non-graspable starts made graspable by one action"),
        ("destroyed", paper.D1_DESTROYED, "trials going graspable -> not graspable"),
    ):
        ref = f"{pv.percent:g}% ({pv.count}/{pv.total})"
        rows.append((f"{note}, over all trials", ref, _pct(s[key]["over_all"])))
        rows.append((f"{note}, over executed trials", ref, _pct(s[key]["over_ok"])))
    rows.append(
        (
            "unrescuable configurations (total)",
            str(p_un["total"]),
            f"{un['total']} ({s['unrescuable_no_action_executed']} with no executed action)",
        )
    )
    objs = [o for o in un if o != "total"] + [o for o in p_un if o not in un and o != "total"]
    for obj in objs:
        rows.append((f"  unrescuable: {obj}", str(p_un.get(obj, "–")), str(un.get(obj, "–"))))
    return pd.DataFrame(rows, columns=["quantity", "paper (D1)", "ours"])


def _claims(eff: pd.DataFrame) -> pd.DataFrame:
    """The paper's Fig. 6 observations (Sec. IV-A), checked on our means."""
    m = {c: eff[f"{c}_mean"].to_dict() for c in ("dx_mm", "dy_mm", "dtheta_deg")}

    def v(c: str, a: str) -> float:
        return float(m[c].get(a, np.nan))

    def opposite(c: str, a: str, b: str) -> str:
        ok = v(c, a) * v(c, b) < 0
        return f"{'holds' if ok else 'does not hold'}: {v(c, a):+.1f} vs {v(c, b):+.1f}"

    dx = pd.Series(m["dx_mm"], dtype=float)
    a1_top = bool(len(dx.dropna())) and dx.idxmax() == "a1"
    rows = [
        (
            "a1 moves the object away (large +x)",
            f"{'holds' if v('dx_mm', 'a1') > 0 else 'does not hold'}: "
            f"{v('dx_mm', 'a1'):+.1f} mm ({'largest' if a1_top else 'not the largest'} mean Δx)",
        ),
        (
            "a8 pulls it forward (-x)",
            f"{'holds' if v('dx_mm', 'a8') < 0 else 'does not hold'}: {v('dx_mm', 'a8'):+.1f} mm",
        ),
        ("a2/a3 rotate in opposite directions (θ, deg)", opposite("dtheta_deg", "a2", "a3")),
        ("a2/a3 also push away (+x)", f"{v('dx_mm', 'a2'):+.1f} / {v('dx_mm', 'a3'):+.1f} mm"),
        ("a4/a5 opposite along y (mm)", opposite("dy_mm", "a4", "a5")),
        ("a6/a7 opposite along y (mm)", opposite("dy_mm", "a6", "a7")),
        ("a9/a10 opposite along y (mm)", opposite("dy_mm", "a9", "a10")),
    ]
    return pd.DataFrame(rows, columns=["paper's observation (Sec. IV-A)", "ours"])


# --------------------------------------------------------------------------- entry points
def dataset_report(df: pd.DataFrame, out_dir: Path) -> dict[str, Any]:
    """Write Fig. 5(a), Fig. 5(b), Fig. 6 (PNG, CSV, md), ``dataset.md`` and ``dataset.json`` into
    ``out_dir``; return the key numbers (see the module docstring for the denominators)."""
    d = _prepare(df)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    a, configs = fig5a_table(d), configuration_table(d)
    b, eff, acts = fig5b_table(configs), effects_table(d), _action_status_table(d)
    hid = hidden_faces_table(d)
    s = _summary(d, configs, b)
    files = [
        _stacked(
            a,
            FIG5A_CATEGORIES,
            _COLORS,
            "trials",
            "Fig. 5(a): trials by graspability before -> after the action",
            out / "fig5a_trials_by_graspability.png",
        ),
        _stacked(
            b,
            FIG5B_CATEGORIES,
            _B_COLORS,
            "configurations (object, position, orientation)",
            "Fig. 5(b): configurations by graspability and single-action rescue",
            out / "fig5b_configurations.png",
        ),
        _fig6(eff, out / "fig6_action_effects.png"),
    ]
    tables = {
        "fig5a_trials_by_graspability": a,
        "fig5b_configurations": b,
        "configurations": configs,
        "fig6_action_effects": eff,
        "actions_status": acts,
        "hidden_faces": hid,
    }
    for name, t in tables.items():
        t.to_csv(out / f"{name}.csv", index=name != "configurations")
        files.append(out / f"{name}.csv")
        if name != "configurations":
            (out / f"{name}.md").write_text(_md(t))
            files.append(out / f"{name}.md")
    ds = ", ".join(f"{k} ({v} trials)" for k, v in s["datasets"].items())
    text = [
        "# Dataset characterization (paper Sec. IV-A, Figs. 5 and 6)",
        f"Datasets: {ds}. The paper's numbers are for D1, whose 600 trials its robot all executed; "
        "here unavailable actions (no collision-free tool path) are not executed, so rates are "
        "given over all trials (an unavailable action leaves the object as it was) and over "
        "executed (ok) trials."
        + (
            ""
            if set(s["datasets"]) == {"d1"}
            else " Note: these trials are not D1 alone, so the "
            "comparison with the paper's D1 numbers is only indicative."
        ),
        "## Paper vs ours",
        _md(_paper_rows(s), index=False),
        "A configuration is graspable when a strict majority of its trials start graspable; "
        "'unrescuable' = not graspable and no executed action ends graspable (including "
        "configurations none of whose actions could be executed). "
        f"Rescued configurations whose only rescuing trials themselves started graspable: "
        f"{s['rescued_only_by_graspable_start_trials']}.",
        "## Fig. 5(a): trials by graspability before -> after",
        "![Fig. 5(a)](fig5a_trials_by_graspability.png)",
        _md(a),
        "## Fig. 5(b): configurations",
        "![Fig. 5(b)](fig5b_configurations.png)",
        _md(b),
        "## Fig. 6: action effects (mean ± sample std over executed trials; θ wrapped)",
        "![Fig. 6](fig6_action_effects.png)",
        _md(_effects_cells(eff), index=False),
        _md(_claims(eff), index=False),
        "## Availability by action",
        _md(acts),
        "## Perception: faces the camera could not see",
        "A face of a perceived box is hidden when the cloud ends there only because the front "
        "frame of the cell hides the rest from the camera (docs/design.md); the box's extent "
        "there is a lower bound, so a trial with such a box, before or after its action, is kept "
        "out of training and of the held-out errors.",
        _md(hid),
    ]
    for status, top in s["top_reasons"].items():
        if top:
            text.append(f"Top {status} reasons (pose/segment index stripped):")
            text.append("\n".join(f"- {r}: {n}" for r, n in top))
    (out / "dataset.md").write_text("\n\n".join(t.strip() for t in text) + "\n")
    files.insert(0, out / "dataset.md")
    s["fig5a"] = {str(k): {c: int(v) for c, v in r.items()} for k, r in a.to_dict("index").items()}
    s["fig5b"] = {str(k): {c: int(v) for c, v in r.items()} for k, r in b.to_dict("index").items()}
    s["fig6"] = {
        str(k): {c: (None if isinstance(v, float) and np.isnan(v) else v) for c, v in r.items()}
        for k, r in eff.to_dict("index").items()
    }
    s["actions"] = {str(k): r for k, r in acts.to_dict("index").items()}
    s["hidden_faces"] = {str(k): r for k, r in hid.to_dict("index").items()}
    s["files"] = [str(f) for f in [*files, out / "dataset.json"]]
    (out / "dataset.json").write_text(json.dumps(s, indent=1, default=int))
    return s


def run_dataset_report(paths: Sequence[Path], out_dir: Path) -> dict[str, Any]:
    """``toolgrasp evaluate dataset``: load the datasets and run :func:`dataset_report`."""
    from toolgrasp_cli.dataset.table import load_trials, require_grasp_labels

    if not paths:
        raise ValueError("no dataset given")
    df = load_trials([Path(p) for p in paths])
    if len(df) == 0:
        from toolgrasp_cli.dataset.mcap_io import DatasetError

        raise DatasetError(
            f"{', '.join(str(p) for p in paths)}: no trials, nothing to characterize"
        )
    require_grasp_labels(df, ", ".join(str(p) for p in paths), "evaluate dataset")
    return dataset_report(df, Path(out_dir))
