"""Build the report of a results folder: `report.md` (figures as PNG files beside it),
`report.html` (self-contained: figures embedded as base64) and `report.pdf` (matplotlib
PdfPages), all from one list of blocks so the three say the same thing."""

from __future__ import annotations

import base64
import html
import io
import math
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from aoibench import __version__
from aoibench.fileio import atomic_write_text, atomic_write_with
from aoibench.problem import InputError
from aoibench.report import figures as F
from aoibench.report.data import Results, comparison, load_results, ranking
from aoibench.report.verdict import check_claims, verdict_lines
from aoibench.solvers.base import NO_PLAN_STATUSES


@dataclass
class Heading:
    text: str
    level: int = 2


@dataclass
class Para:
    text: str  # Markdown: **bold**, `code`, "- " bullets


@dataclass
class TableBlock:
    df: pd.DataFrame  # already formatted as strings


@dataclass
class FigureBlock:
    name: str
    caption: str
    fig: object  # matplotlib Figure
    png: bytes = b""


def _fmt(x: object, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) >= 1e4 else f"{x:.{digits}f}"
    return str(x)


def _comparison_table(comp: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for _, r in comp.iterrows():
        aoi = "—" if math.isnan(r["mean_aoi"]) else f"{r['mean_aoi']:.3f} ± {r['mean_aoi_std']:.3f}"
        rows.append({
            "instance": r["instance"], "solver": r["solver"], "seeds": str(r["seeds"]),
            "mean_aoi (± std)": aoi, "final energy": _fmt(r["mean_final_energy"], 1),
            "wall s": _fmt(r["wall_s"], 2), "limit s": _fmt(r["time_limit_s"], 0),
            "status": r["status"], "÷ bound": _fmt(r["ratio_lb"], 3),
            "÷ best": _fmt(r["ratio_best"], 3), "gap": _fmt(r["gap"], 3),
        })
    return pd.DataFrame(rows)


def _split_bullets(lines: list[str]) -> list[list[str]]:
    head = [x for x in lines if not x.startswith("- ")]
    bullets = [x for x in lines if x.startswith("- ")]
    return [part for part in (head, bullets) if part]


def build_blocks(res: Results, maps: list[str] | None = None) -> list:
    comp = comparison(res)
    rank = ranking(comp)
    t = res.table
    counts = t["status"].value_counts().to_dict()
    limits = sorted({_fmt(x, 0) for x in t["time_limit_s"]})
    blocks: list = [
        Heading("aoibench report", 1),
        Para(f"Results `{res.root}`: {t['instance'].nunique()} instances, "
             f"{t['solver'].nunique()} solvers, {len(t)} cells "
             f"({', '.join(f'{k}: {v}' for k, v in sorted(counts.items()))}); "
             f"time limit per cell {', '.join(limits)} s; aoibench {__version__}. "
             "Every score is the harness's re-simulation of the solver's plan."),
        Heading("Verdict on the paper's headline claims"),
        *[Para("\n".join(part)) for part in _split_bullets(verdict_lines(check_claims(res), res))],
        Heading("Ranking"),
        Para("Rank 1 = lowest mean_aoi (mean over seeds) on an instance; a solver with no plan "
             "on an instance ranks last there. Wins = instances where it ranks first "
             "(ties count for each)."),
        TableBlock(pd.DataFrame({
            "solver": rank["solver"], "mean rank": [f"{x:.2f}" for x in rank["mean_rank"]],
            "wins": [str(int(x)) for x in rank["wins"]],
            "instances": [str(int(x)) for x in rank["instances"]],
        })),
    ]
    prof = F.performance_profile(comp, res)
    if prof is not None:
        blocks.append(FigureBlock(
            "performance_profile",
            "Dolan–Moré performance profile of mean_aoi: the share of instances on which a "
            "solver is within a factor τ of the best solver there (higher and further left is "
            "better; a failed cell never counts).", prof))
    blocks.append(Heading("The paper's figures, reproduced"))
    blocks.append(Para("Instances are matched to figures by content (11×11 grid of 100 m, "
                       "T = 60, and each figure's directions, UAVs, devices and radius). Every "
                       "solver is drawn; the random walks are the black reference lines, the "
                       "DQN is red, the lower bound grey dotted."))
    for name, caption, fig in F.paper_figures(res):
        if fig is None:
            blocks.append(Para(f"*{caption.split(':')[0]}: not drawn — the results hold no "
                               "instance of this setting.*"))
        else:
            blocks.append(FigureBlock(name, caption, fig))
    scat = F.energy_scatter(comp, res)
    if scat is not None:
        blocks.append(Heading("AoI vs energy"))
        blocks.append(FigureBlock("aoi_vs_energy", "mean_aoi (lower is better) against the "
                                  "mean final battery (higher is better), one point per "
                                  "instance and solver, one panel per instance family.", scat))
    blocks.append(Heading("Trajectory maps"))
    for name in maps or []:
        if name not in res.instances:
            raise InputError(f"no instance {name!r} in these results", field="--maps")
    names = maps if maps else F.choose_map_instances(res)
    for name in names:
        fig = F.trajectory_map(res, name)
        if fig is not None:
            blocks.append(FigureBlock(
                f"map_{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}",
                f"Plans on {name}, re-simulated (lowest seed per solver): grid, depots "
                "(green squares), BS (star), devices with their coverage circles to scale, "
                "each UAV's path coloured by slot, switches to returning (x) and landings (v).",
                fig))
    from aoibench.report.stats import stats_section  # IQM, 95% CIs, P(improvement)

    sec = stats_section(t)
    blocks.append(Heading(sec.title))
    blocks += [TableBlock(p) if isinstance(p, pd.DataFrame) else Para(p) if isinstance(p, str)
               else FigureBlock(p.name, p.caption, p.fig) for p in sec.parts]
    blocks.append(Heading("Comparison per instance and solver"))
    blocks.append(Para("mean_aoi over seeds (± population std), mean final battery (quanta), "
                       "mean solver wall time, the time limit it ran under, statuses, the ratio "
                       "to the instance's lower bound and to the best plan found, and the "
                       "solver's own MILP/CP-SAT gap where it reports one."
                       + (f" Lower bound: {res.lower_bound_note}." if res.lower_bound_note
                          else "")))
    blocks.append(TableBlock(_comparison_table(comp)))
    failed = t[t["status"].isin(NO_PLAN_STATUSES)]
    if len(failed):
        blocks.append(Heading("Cells without a plan"))
        blocks.append(TableBlock(pd.DataFrame({
            "instance": failed["instance"], "solver": failed["solver"],
            "seed": failed["seed"].astype(str), "status": failed["status"],
            "message": failed["message"].str.slice(0, 160),
        })))
    return blocks


# ---------------------------------------------------------------------------------------------
# Renderers


def _md_table(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(str(r[c]).replace("|", "\\|") for c in cols) + " |")
    return "\n".join(lines)


def render_markdown(blocks: list, fig_dir: str) -> str:
    out = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, Para):
            out.append(b.text)
        elif isinstance(b, TableBlock):
            out.append(_md_table(b.df))
        elif isinstance(b, FigureBlock):
            out.append(f"![{b.name}]({fig_dir}/{b.name}.png)\n\n*{b.caption}*")
    return "\n\n".join(out) + "\n"


def _inline_html(text: str) -> str:
    s = html.escape(text)
    s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
    s = re.sub(r"`(.+?)`", r"<code>\1</code>", s)
    s = re.sub(r"(?<!\w)\*(.+?)\*(?!\w)", r"<em>\1</em>", s)
    return s


def render_html(blocks: list) -> str:
    body = []
    for b in blocks:
        if isinstance(b, Heading):
            body.append(f"<h{b.level}>{html.escape(b.text)}</h{b.level}>")
        elif isinstance(b, Para):
            lines = b.text.split("\n")
            if all(line.startswith("- ") for line in lines if line):
                items = "".join(f"<li>{_inline_html(line[2:])}</li>" for line in lines if line)
                body.append(f"<ul>{items}</ul>")
            else:
                body.append("".join(f"<p>{_inline_html(line)}</p>" for line in lines if line))
        elif isinstance(b, TableBlock):
            head = "".join(f"<th>{html.escape(str(c))}</th>" for c in b.df.columns)
            rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in r) + "</tr>"
                for r in b.df.itertuples(index=False)
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif isinstance(b, FigureBlock):
            data = base64.b64encode(b.png).decode()
            body.append(f'<figure id="{b.name}"><img alt="{b.name}" '
                        f'src="data:image/png;base64,{data}"/>'
                        f"<figcaption>{_inline_html(b.caption)}</figcaption></figure>")
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;"
        "color:#222}table{border-collapse:collapse;font-size:12px;margin:1em 0}"
        "th,td{border:1px solid #ccc;padding:2px 6px;text-align:left}th{background:#f3f3f3}"
        "img{max-width:100%}figcaption{font-size:13px;color:#555}code{background:#f3f3f3}"
    )
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>aoibench report"
            f"</title><style>{style}</style></head><body>\n" + "\n".join(body)
            + "\n</body></html>\n")


def render_pdf(blocks: list, path: Path) -> None:
    """Text pages (headings, paragraphs, tables in monospace) and one page per figure."""
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages

    lines: list[tuple[str, str]] = []  # (kind, text)

    def flush(pdf: PdfPages) -> None:
        fig, y = None, 0.0
        for kind, text in lines:
            step = 0.045 if kind == "h" else 0.0175
            if fig is None or y - step < 0.03:
                if fig is not None:
                    pdf.savefig(fig)
                    plt.close(fig)
                fig, y = plt.figure(figsize=(11.69, 8.27)), 0.96  # A4 landscape: wide tables
            if kind == "h":
                y -= 0.012
            fig.text(0.05, y, text, fontsize=12 if kind == "h" else 7,
                     family="sans-serif" if kind == "h" else "monospace",
                     weight="bold" if kind == "h" else "normal", va="top")
            y -= step - (0.012 if kind == "h" else 0)
        if fig is not None:
            pdf.savefig(fig)
            plt.close(fig)
        lines.clear()

    with PdfPages(path) as pdf:
        for b in blocks:
            if isinstance(b, Heading):
                lines.append(("h", b.text))
            elif isinstance(b, Para):
                plain = re.sub(r"[*`]", "", b.text)
                for para in plain.split("\n"):
                    lines.extend(("p", w) for w in textwrap.wrap(para, 150) or [""])
            elif isinstance(b, TableBlock):
                for w in b.df.to_string(index=False, max_colwidth=40).split("\n"):
                    lines.append(("p", w[:170]))
            elif isinstance(b, FigureBlock):
                flush(pdf)
                b.fig.text(0.01, 0.005, textwrap.fill(b.caption, 160), fontsize=6, va="bottom")
                pdf.savefig(b.fig)
        flush(pdf)
        info = pdf.infodict()
        info["Title"] = "aoibench report"


def make_report(results: Path, dest: Path, *, maps: list[str] | None = None) -> list[Path]:
    """Write report.md (+ figures/*.png), report.html and report.pdf; return their paths."""
    import matplotlib.pyplot as plt

    res = load_results(Path(results))
    dest = Path(dest)
    fig_dir = dest / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    blocks = build_blocks(res, maps)
    try:
        for b in blocks:
            if isinstance(b, FigureBlock):
                buf = io.BytesIO()
                b.fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
                b.png = buf.getvalue()
                (fig_dir / f"{b.name}.png").write_bytes(b.png)
        md, page, pdf = dest / "report.md", dest / "report.html", dest / "report.pdf"
        atomic_write_text(md, render_markdown(blocks, "figures"))
        atomic_write_text(page, render_html(blocks))
        atomic_write_with(pdf, lambda tmp: render_pdf(blocks, tmp))
    finally:
        for b in blocks:
            if isinstance(b, FigureBlock):
                plt.close(b.fig)
    return [md, page, pdf]
