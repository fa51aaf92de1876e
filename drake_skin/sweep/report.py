"""The envelope of a sweep: one self-contained HTML page over its results.csv.

``write_sweep_report(spec, out_dir)`` writes ``out_dir/report.html``:

- **the envelope**: the robot's skin at its initial pose (the base scenario's
  ``robot`` settings), each of its segments coloured by the worst peak contact
  force any variant put on it, against the ISO/TS 15066 quasi-static limit of
  the body region the touch represents (:func:`drake_skin.expectations.contact_regions`
  of the scenario's checks; by default a person's hands and fingers, 140 N),
  drawn from two sides; and the same numbers per segment as a table;
- **histograms** of the outcome metrics over the finished variants;
- **the worst variants** (highest peak contact force), each with the command
  that reruns it alone (:func:`drake_skin.sweep.spec.rerun_command`), the
  checks that failed most often, and the failed variants with their errors.

Like a run's report (:mod:`drake_skin.run.report`, whose style and helpers it
shares) the file needs no network: inline CSS, PNGs as ``data:`` URIs, every
string from the results escaped.
"""

from __future__ import annotations

import base64
import io
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drake_skin.expectations import contact_regions, format_number
from drake_skin.iso15066 import REGIONS, SOURCE
from drake_skin.run.report import _CSS, _e, _share
from drake_skin.scenario import Scenario, load_layout, resolve_model_path
from drake_skin.sweep.runner import RESULTS_NAME, read_results
from drake_skin.sweep.spec import SweepSpec, rerun_command, variant

__all__ = ["REPORT_NAME", "envelope", "write_sweep_report"]

#: The report's file name in a sweep's folder.
REPORT_NAME = "report.html"
#: How many of the worst variants the report lists.
WORST = 10

#: The histograms: column, title, unit.
HISTOGRAMS = (
    ("peak_contact_force", "Peak contact force", "N"),
    ("peak_pressure", "Peak pressure", "N"),
    ("touched_normal_displacement_m", "Touched point's displacement along its normal", "m"),
    ("min_self_collision_distance_m", "Minimum self-collision distance", "m"),
    ("wall_time_s", "Wall time per variant", "s"),
)

_SWEEP_CSS = """
code.cmd { display: block; white-space: pre-wrap; word-break: break-all; font-size: 0.85em;
           background: #f6f6f8; padding: 0.3em 0.5em; border: 1px solid #ddd; }
td.err { color: #9b1c12; font-size: 0.9em; }
"""


def _float(text: str | None) -> float | None:
    try:
        value = float(text) if text not in (None, "") else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) else None


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _figure(data: str, caption: str, alt: str) -> str:
    return (f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def envelope(rows: Sequence[dict]) -> dict[int, tuple[float, int]]:
    """Segment id → (worst peak contact force [N], the variant that made it), over
    the finished rows (their ``segment_peak_forces``)."""
    worst: dict[int, tuple[float, int]] = {}
    for row in rows:
        if row.get("status") != "ok":
            continue
        for item in (row.get("segment_peak_forces") or "").split():
            seg, _, force = item.partition("=")
            value = _float(force)
            if value is None or not seg.isdigit():
                continue
            if int(seg) not in worst or value > worst[int(seg)][0]:
                worst[int(seg)] = (value, int(row["variant"]))
    return worst


def _world_patches(scenario: Scenario, layout) -> list[np.ndarray]:
    """Each segment's patch mesh as world-frame triangles (T, 3, 3), initial pose."""
    from pydrake.multibody.plant import MultibodyPlant

    from drake_skin.model.robot_model import add_robot
    from drake_skin.station.build import initial_robot_positions
    from drake_skin.visualization.geometry import patch_surface

    plant = MultibodyPlant(time_step=1e-3)
    robot = add_robot(plant, model_file=resolve_model_path(scenario.robot.model),
                      couple_fingers=False)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot, initial_robot_positions(scenario))
    patches = []
    for i, link in enumerate(layout.links):
        X = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(link, robot))
        vertices, faces = patch_surface(layout, i, resolution=4, lift=0.0)
        world = (X.rotation().matrix() @ vertices.T).T + X.translation()
        patches.append(world[faces])
    return patches


def _envelope_figure(scenario: Scenario, layout, worst: dict, limit: float,
                     region_title: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    patches = _world_patches(scenario, layout)
    norm = colors.Normalize(vmin=0.0, vmax=limit)
    cmap = matplotlib.colormaps["RdYlGn_r"]
    points = np.concatenate([p.reshape(-1, 3) for p in patches])
    low, high = points.min(axis=0), points.max(axis=0)
    centre, half = (low + high) / 2, (high - low).max() / 2 + 0.02
    fig = plt.figure(figsize=(12, 6.2))
    for k, (elev, azim, side) in enumerate(((18, -55, "front"), (18, 125, "back"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        for i, tri in enumerate(patches):
            seg = int(layout.ids[i])
            if seg in worst:
                force = worst[seg][0]
                face = cmap(norm(min(force, limit)))
                edge, width = ("black", 1.2) if force > limit else ("0.3", 0.3)
            else:
                face, edge, width = (0.85, 0.85, 0.85, 1.0), "0.6", 0.2
            ax.add_collection3d(Poly3DCollection(tri, facecolors=[face], edgecolors=edge,
                                                 linewidths=width))
            if seg in worst:
                c = tri.reshape(-1, 3).mean(axis=0)
                ax.text(*c, str(seg), fontsize=6, ha="center", va="center")
        for axis, c in zip("xyz", centre, strict=True):
            getattr(ax, f"set_{axis}lim")(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"from the {side}")
    mappable = cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = fig.colorbar(mappable, ax=fig.axes, shrink=0.7, pad=0.08)
    bar.set_label(f"worst peak contact force [N] (top: the {region_title} limit, "
                  f"{format_number(limit)} N)")
    return _png(fig)


def _envelope_table(layout, worst: dict, limit: float) -> str:
    rows = []
    for i, seg in enumerate(int(s) for s in layout.ids):
        if seg not in worst:
            continue
        force, index = worst[seg]
        rows.append(f'<tr><td>{seg}</td><td>{_e(layout.links[i])}</td>'
                    f'<td class="num">{_e(format_number(force))} N</td>{_share(force, limit)}'
                    f'<td class="num">{index}</td></tr>')
    if not rows:
        return "<p>No finished variant touched a segment.</p>"
    untouched = [str(int(s)) for s in layout.ids if int(s) not in worst]
    note = (f'<p class="note">Not touched by any variant (grey): {_e(", ".join(untouched))}.</p>'
            if untouched else "")
    return ('<table id="envelope-table"><thead><tr><th>Segment</th><th>Link</th>'
            '<th>Worst peak contact force</th><th>Share of the limit</th><th>Within</th>'
            '<th>Variant</th></tr></thead><tbody>' + "".join(rows) + "</tbody></table>" + note)


def _histograms(rows: Sequence[dict], limit: float) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    for column, title, unit in HISTOGRAMS:
        values = [v for v in (_float(r.get(column)) for r in rows if r.get("status") == "ok")
                  if v is not None]
        if not values:
            continue
        fig, ax = plt.subplots(figsize=(5.2, 3.2))
        ax.hist(values, bins=min(30, max(5, int(math.sqrt(len(values))) * 2)), color="#5b8def")
        if column == "peak_contact_force":
            ax.axvline(limit, color="#d93025", linestyle="--", label=f"limit {limit:g} N")
            ax.legend()
        ax.set_xlabel(f"{title} [{unit}]")
        ax.set_ylabel("variants")
        ax.set_title(f"{title} ({len(values)} variants)", fontsize=10)
        figures.append(_figure(_png(fig), f"{title}: {len(values)} variants", column))
    return "".join(figures) or "<p>No finished variant yet.</p>"


def _worst(spec: SweepSpec, rows: Sequence[dict], limit: float) -> str:
    ok = [r for r in rows if r.get("status") == "ok" and _float(r.get("peak_contact_force"))
          is not None]
    ok.sort(key=lambda r: (-_float(r["peak_contact_force"]), int(r["variant"])))
    if not ok:
        return "<p>No finished variant yet.</p>"
    items = []
    for r in ok[:WORST]:
        index = int(r["variant"])
        values = "".join(f"<li><code>{_e(p)}</code> = {_e(r.get(p, ''))}</li>"
                         for p in spec.paths)
        command = ""
        if index < spec.total:
            command = (f'<code class="cmd">{_e(rerun_command(spec, variant(spec, index)))}'
                       "</code>")
        force = _float(r["peak_contact_force"])
        items.append(
            f'<tr data-variant="{index}"><td class="num">{index}</td>'
            f'<td class="num">{_e(r["seed"])}</td><td><ul>{values}</ul></td>'
            f'<td class="num">{_e(format_number(force))} N (segment '
            f'{_e(r.get("peak_force_segment", ""))})</td>{_share(force, limit)}'
            f'<td class="num">{_e(r.get("checks_failed", ""))}</td></tr>'
            f'<tr class="cmd"><td colspan="7">{command}</td></tr>')
    return ('<table id="worst"><thead><tr><th>Variant</th><th>Seed</th><th>Values</th>'
            '<th>Peak contact force</th><th>Share of the limit</th><th>Within</th>'
            '<th>Checks failed</th></tr></thead><tbody>' + "".join(items) + "</tbody></table>")


def _failed_checks(rows: Sequence[dict]) -> str:
    counts = Counter(name.strip() for r in rows if r.get("status") == "ok"
                     for name in (r.get("failed_checks") or "").split(";") if name.strip())
    if not counts:
        return "<p>No declared check failed in any finished variant.</p>"
    body = "".join(f'<tr><td>{_e(name)}</td><td class="num">{n}</td></tr>'
                   for name, n in counts.most_common())
    return ('<table id="failed-checks"><thead><tr><th>Check</th><th>Variants that failed it'
            '</th></tr></thead><tbody>' + body + "</tbody></table>")


def _failures(spec: SweepSpec, rows: Sequence[dict]) -> str:
    failed = [r for r in rows if r.get("status") != "ok"]
    if not failed:
        return "<p>No variant failed.</p>"
    def values(r: dict) -> str:
        return ", ".join(f"{p} = {r.get(p, '')}" for p in spec.paths)

    body = "".join(
        f'<tr><td class="num">{_e(r["variant"])}</td><td>{_e(values(r))}</td>'
        f'<td class="err">{_e(r.get("error", ""))}</td></tr>' for r in failed)
    return ('<table id="failures"><thead><tr><th>Variant</th><th>Values</th><th>Error</th>'
            '</tr></thead><tbody>' + body + "</tbody></table>")


def _facts(spec: SweepSpec, rows: Sequence[dict]) -> str:
    ok = sum(r.get("status") == "ok" for r in rows)
    walls = [v for v in (_float(r.get("wall_time_s")) for r in rows) if v is not None]
    overheads = [v for v in (_float(r.get("overhead_s")) for r in rows) if v is not None]
    facts = [("Spec", spec.source), ("Scenario", spec.scenario
                                     + (f" ({spec.scenario_name})" if spec.scenario_name else "")),
             ("Seed", str(spec.seed)),
             ("Variants", f"{len(rows)} of {spec.total} finished: {ok} ok, {len(rows) - ok} "
                          "failed"),
             ("Varied", ", ".join(spec.paths) or "only the seed"),
             ("Wall time, summed over the variants", f"{sum(walls):.1f} s")]
    if overheads:
        facts.append(("Overhead per variant beyond the simulation (median)",
                      f"{float(np.median(overheads)):.2f} s"))
    return '<table id="facts"><tbody>' + "".join(
        f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in facts) + "</tbody></table>"


def write_sweep_report(spec: SweepSpec, out_dir: str | Path,
                       rows: Sequence[dict] | None = None) -> Path:
    """Write ``out_dir/report.html`` for the sweep ``spec`` over ``rows`` (default:
    ``out_dir/results.csv``, the variants of this spec); return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if rows is None:
        rows = read_results(out / RESULTS_NAME)
    rows = sorted((r for r in rows if int(r["variant"]) < spec.total),
                  key=lambda r: int(r["variant"]))
    region = REGIONS[contact_regions(spec.base.checks)[0]]
    limit = region.quasi_static_n
    layout = load_layout(spec.base)
    worst = envelope(rows)
    over = sum(force > limit for force, _ in worst.values())
    banner = (f'<p id="overall" class="banner fail">{over} segment(s) over the '
              f'{_e(region.title.lower())} limit</p>' if over else
              f'<p id="overall" class="banner pass">Every segment within the '
              f'{_e(region.title.lower())} limit</p>' if worst else
              '<p id="overall" class="banner none">No contact yet</p>')
    figure = _figure(_envelope_figure(spec.base, layout, worst, limit, region.title.lower()),
                     "The skin at the initial pose, coloured by the worst peak contact force "
                     "of any variant (grey: never touched; black edge: over the limit)",
                     "envelope")
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(spec.name)}: drake_skin sweep report</title>"
        f"<style>{_CSS}{_SWEEP_CSS}</style></head><body>"
        f'<header><h1 id="name">{_e(spec.name)}</h1>'
        f'<p class="purpose" id="purpose">{_e(spec.description)}</p>{banner}</header>'
        f'<section id="envelope"><h2>The envelope: worst peak contact force per segment</h2>'
        f"<p>Against the quasi-static limit of ISO/TS 15066 for "
        f"<strong>{_e(region.title.lower())}</strong>: {format_number(limit)} N "
        f"({_e(SOURCE)}).</p>{figure}{_envelope_table(layout, worst, limit)}"
        '<p class="note">The peak is the simulated true contact force per skin segment; the '
        "comparison with the standard's limits is a plausibility check, not a certification "
        "(docs/safety.md).</p></section>"
        f'<section id="histograms"><h2>Metrics</h2>{_histograms(rows, limit)}</section>'
        f'<section id="worst-variants"><h2>The worst variants</h2>'
        f"<p>The {WORST} highest peak contact forces; each command reruns its variant alone."
        f"</p>{_worst(spec, rows, limit)}</section>"
        f'<section id="checks"><h2>Failed checks</h2>{_failed_checks(rows)}</section>'
        f'<section id="failed"><h2>Failed variants</h2>{_failures(spec, rows)}</section>'
        f'<section id="run"><h2>Sweep</h2>{_facts(spec, rows)}</section>'
        "</body></html>\n")
    path = out / REPORT_NAME
    path.write_text(page, encoding="utf-8")
    return path
